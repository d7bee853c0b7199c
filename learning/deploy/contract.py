"""The deployment contract written next to the exported graph (``policy.json``).

Graph I/O names and shapes come from the :class:`PolicyGraph` (i.e. from the checkpoint); rates, PD law, action
scale, default pose, observation scales and the depth clip range are the defaults of the training env config
(``sim/newton_env/config.py``, ``sim/lite3.py``, ``sim/raycast_depth``), which is what ``scripts/train.py`` trains
with; the observation layout is the env's table (``sim/newton_env/observation_layout.py``). The checkpoint does
not store the env config, so a run trained with other env settings must override them.
"""

from __future__ import annotations

import dataclasses
import math

from learning.deploy.policy_graph import PolicyGraph
from sim.newton_env.observation_layout import contract_layout

CONTRACT_FORMAT = "kivi-deploy/1"

_INPUT_DOC = {
    "obs": "o_t (raw, unnormalised; the normaliser is inside the graph), layout in 'observation'",
    "history": "previous call's history_out (o_{t-L..t-1}, oldest first); anything when is_first = 1",
    "depth": "2-frame depth buffer in [0, 1] (0 = near, 1 = far), older frame first; see 'depth'",
    "memory": "previous call's memory_out; anything when is_first = 1 (replaced by the learned initial state)",
    "is_first": "1.0 on the first step of an episode (after start / re-start), else 0.0",
}
_OUTPUT_DOC = {
    "actions": "a_t; joint target q* = default_joint_pos + action_scale * clip(a_t, -action_clip, action_clip)",
    "memory_out": "new recurrent state: feed back as 'memory' on the next call",
    "history_out": "o^H_t = history with o_t appended (what the estimator saw): feed back as 'history'",
}


def _field_defaults(cls) -> dict:
    return {f.name: f.default for f in dataclasses.fields(cls) if f.default is not dataclasses.MISSING}


def _env_defaults() -> dict:
    from sim import lite3
    from sim.newton_env.config import CommandsCfg, ObservationCfg, RobotCfg, SimCfg
    from sim.raycast_depth.camera_model import DepthCameraCfg
    from sim.raycast_depth.depth_sensor import DepthSensorCfg
    from sim.raycast_depth.disturbances import DepthDisturbanceCfg

    sim_cfg = SimCfg()
    robot = _field_defaults(RobotCfg)  # RobotCfg() would require the USD file
    obs = ObservationCfg()
    cam = DepthCameraCfg()
    sensor = DepthSensorCfg()
    lat = DepthDisturbanceCfg.train().latency
    return {
        "lite3": lite3,
        "sim": sim_cfg,
        "commands": CommandsCfg(),
        "robot": robot,
        "obs": obs,
        "cam": cam,
        "sensor": sensor,
        "latency": lat,
    }


def _io(names, shapes, docs) -> list[dict]:
    return [{"name": n, "shape": ["B", *shapes[n]], "dtype": "float32", "description": docs[n]} for n in names]


def build_contract(
    graph: PolicyGraph,
    variant: str,
    files: dict[str, str] | None = None,
    checkpoint: str | None = None,
    iteration: int | None = None,
) -> dict:
    """The JSON-serialisable deployment contract of ``graph`` (see docs/DEPLOYMENT.md)."""
    d = _env_defaults()
    lite3, sim_cfg, robot, obs_cfg, cam, sensor = d["lite3"], d["sim"], d["robot"], d["obs"], d["cam"], d["sensor"]
    policy_dt = sim_cfg.physics_dt * sim_cfg.decimation
    joints = list(lite3.JOINT_NAMES)
    default_pos = [lite3.DEFAULT_JOINT_POS[n.split("_")[1]] for n in joints]
    layout = contract_layout(obs_cfg)  # sim/newton_env/observation_layout.py: the env's own table
    contract = {
        "format": CONTRACT_FORMAT,
        "variant": variant,
        "checkpoint": checkpoint,
        "iteration": iteration,
        "files": dict(files or {}),
        "inputs": _io(graph.input_names, graph.input_shapes, _INPUT_DOC),
        "outputs": _io(graph.output_names, graph.output_shapes, _OUTPUT_DOC),
        "feedback": ({"memory_out": "memory"} if graph.is_recurrent else {}) | {"history_out": "history"},
        "memory": {
            "kind": graph.memory_kind,
            "shape": list(graph.state_shape) if graph.state_shape is not None else None,
            "reset": "inside the graph where is_first != 0 (learned tokens / zero GRU hidden)",
        },
        "normalization": "rsl-rl empirical normalisers (actor obs and estimator history) are baked into the graph: "
        "feed raw scaled observations",
        "rates": {
            "policy_hz": round(1.0 / policy_dt, 6),
            "depth_hz": round(1.0 / (policy_dt * sensor.update_period), 6) if graph.use_vision else None,
            "depth_update_period_steps": sensor.update_period if graph.use_vision else None,
            "pd_hz": round(1.0 / sim_cfg.physics_dt, 6),
            "decimation": sim_cfg.decimation,
        },
        "control": {
            "law": "tau = clip(kp * (default_joint_pos + action_scale * a - q) - kd * qd, -effort_limit, effort_limit)",
            "kp": robot["kp"],
            "kd": robot["kd"],
            "action_scale": robot["action_scale"],
            "action_clip": robot["action_clip"],
            "effort_limit": [lite3.EFFORT_LIMITS[n.split("_")[1]] for n in joints],
            "position_limits": [list(lite3.POSITION_LIMITS[n.split("_")[1]]) for n in joints],
        },
        "joints": {"order": "FL, FR, HL, HR x (HipX, HipY, Knee)", "names": joints, "default_pos": default_pos},
        "observation": {"dim": graph.obs_dim, "history_length": graph.history_len, "layout": layout},
        "command_ranges_trained": {
            "lin_vel_x": list(d["commands"].lin_vel_x),
            "lin_vel_y": list(d["commands"].lin_vel_y),
            "ang_vel_yaw": list(d["commands"].ang_vel_yaw),
            "stand_below_speed": d["commands"].small_command_threshold,
        },
    }
    if graph.use_vision:
        c, h, w = graph.depth_shape  # type: ignore[misc]
        contract["depth"] = {
            "frames": c,
            "height": h,
            "width": w,
            "order": "older first",
            "near_m": cam.near,
            "far_m": cam.far,
            "normalization": "(clip(depth_m, near, far) - near) / (far - near); holes filled before the clip",
            "raw": {"sensor": "RealSense D435i", "width": 848, "height": 480, "units": "mm (uint16), 0 = no data"},
            "preprocess": {
                "function": "robot_runtime.depth.preprocess_depth_cv",
                "kwargs": {
                    "near": cam.near,
                    "far": cam.far,
                    "width": w,
                    "height": h,
                    "hole_fill": "nearest",
                    "interpolation": "area",
                },
            },
            "update_period_steps": sensor.update_period,
            "latency_steps_trained": {"base": sensor.latency, "random_extra_max": d["latency"].max_extra_steps},
            "camera": {
                "hfov_deg": cam.hfov_deg,
                "vfov_deg": cam.vfov_deg,
                "pos_offset_m": list(cam.pos_offset),
                "pitch_down_deg": cam.pitch_deg,
            },
        }
        if (h, w) != (cam.height, cam.width):
            contract["depth"]["note"] = (
                f"checkpoint depth {w}x{h} differs from the DepthCameraCfg default "
                f"{cam.width}x{cam.height}: the checkpoint's resolution is used"
            )
    _check_finite(contract)
    return contract


def _check_finite(obj) -> None:
    if isinstance(obj, float) and not math.isfinite(obj):
        raise ValueError(f"contract value {obj} is not finite")
    if isinstance(obj, dict):
        for v in obj.values():
            _check_finite(v)
    elif isinstance(obj, list):
        for v in obj:
            _check_finite(v)

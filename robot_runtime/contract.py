"""Reading and checking ``policy.json``, the deployment contract written next to the exported graph.

Only what a robot deployment needs is read: graph I/O names and shapes, rates, the PD law, joints, the
observation layout and the depth path. Every problem raises :class:`ContractError` with one line naming the
field (``docs/DEPLOYMENT.md`` describes the file).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path

from robot_runtime.depth import HOLE_FILLS, INTERPOLATIONS

CONTRACT_FORMAT = "kivi-deploy/1"
OBSERVATION_TERMS = ("ang_vel", "projected_gravity", "command", "joint_pos", "joint_vel", "last_action")
"""The observation terms ``observation.layout`` may name (the robot runtime knows how to fill each)."""
TERM_WIDTHS = {"ang_vel": 3, "projected_gravity": 3, "command": 3, "joint_pos": 12, "joint_vel": 12, "last_action": 12}


PREPROCESS_KEYS = {"near", "far", "width", "height", "hole_fill", "interpolation"}
"""Keyword arguments of ``robot_runtime.depth.preprocess_depth_cv`` a contract may set."""


class ContractError(ValueError):
    """The contract (or the graph against it) is unusable; the message names the field."""


@dataclass(frozen=True)
class ObservationTerm:
    """One entry of ``observation.layout``: ``obs[start:stop] = value * scale``."""

    name: str
    start: int
    stop: int
    scale: tuple[float, ...]


@dataclass(frozen=True)
class DepthSpec:
    """The depth path of a vision policy (section ``depth``).

    Attributes:
        frames, height, width: buffer shape of the graph's ``depth`` input (without batch).
        near_m, far_m: clip range, metres.
        preprocess: keyword arguments of ``robot_runtime.depth.preprocess_depth_cv``.
        update_period_steps: policy steps between new frames (5 at 50 Hz -> 10 Hz).
        hfov_deg, vfov_deg: full field of view, degrees.
        pos_offset_m: optical centre in the base frame, metres.
        pitch_down_deg: downward pitch of the optical axis, degrees.
        raw_width, raw_height: native sensor resolution, pixels.
    """

    frames: int
    height: int
    width: int
    near_m: float
    far_m: float
    preprocess: dict
    update_period_steps: int
    hfov_deg: float
    vfov_deg: float
    pos_offset_m: tuple[float, float, float]
    pitch_down_deg: float
    raw_width: int
    raw_height: int


@dataclass(frozen=True)
class Contract:
    """The parsed contract. Joint-indexed tuples are in ``joint_names`` order; shapes exclude the batch."""

    path: Path
    variant: str
    iteration: int | None
    inputs: dict[str, tuple[int, ...]]
    outputs: dict[str, tuple[int, ...]]
    feedback: dict[str, str]
    policy_hz: float
    pd_hz: float
    decimation: int
    kp: float
    kd: float
    action_scale: float
    action_clip: float
    effort_limit: tuple[float, ...]
    position_limits: tuple[tuple[float, float], ...]
    joint_names: tuple[str, ...]
    default_pos: tuple[float, ...]
    obs_dim: int
    history_length: int
    layout: tuple[ObservationTerm, ...]
    depth: DepthSpec | None

    @property
    def num_joints(self) -> int:
        return len(self.joint_names)

    @property
    def uses_vision(self) -> bool:
        return "depth" in self.inputs

    @property
    def is_recurrent(self) -> bool:
        return "memory" in self.inputs


def _get(obj: dict, key: str, where: str):
    if not isinstance(obj, dict) or key not in obj:
        raise ContractError(f"contract field '{where}{key}' is missing")
    return obj[key]


def _number(value, where: str, positive: bool = False) -> float:
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value):
        raise ContractError(f"contract field '{where}' must be a finite number, got {value!r}")
    if positive and value <= 0:
        raise ContractError(f"contract field '{where}' must be > 0, got {value!r}")
    return float(value)


def _int(value, where: str, minimum: int = 1) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < minimum:
        raise ContractError(f"contract field '{where}' must be an int >= {minimum}, got {value!r}")
    return value


def _numbers(value, where: str, length: int) -> tuple[float, ...]:
    if not isinstance(value, list) or len(value) != length:
        raise ContractError(f"contract field '{where}' must be a list of {length} numbers, got {value!r}")
    return tuple(_number(v, f"{where}[{i}]") for i, v in enumerate(value))


def _io(entries, where: str) -> dict[str, tuple[int, ...]]:
    if not isinstance(entries, list) or not entries:
        raise ContractError(f"contract field '{where}' must be a non-empty list of {{name, shape}}")
    out: dict[str, tuple[int, ...]] = {}
    for i, e in enumerate(entries):
        name = _get(e, "name", f"{where}[{i}].")
        shape = _get(e, "shape", f"{where}[{i}].")
        if not isinstance(name, str) or not name:
            raise ContractError(f"contract field '{where}[{i}].name' must be a non-empty string, got {name!r}")
        if not isinstance(shape, list) or not shape or shape[0] != "B":
            raise ContractError(f"contract field '{where}[{i}].shape' must start with the batch 'B', got {shape!r}")
        if name in out:
            raise ContractError(f"contract field '{where}' names '{name}' twice")
        out[name] = tuple(_int(d, f"{where}[{i}].shape[{k + 1}]") for k, d in enumerate(shape[1:]))
    return out


def _layout(entries, obs_dim: int) -> tuple[ObservationTerm, ...]:
    where = "observation.layout"
    if not isinstance(entries, list) or not entries:
        raise ContractError(f"contract field '{where}' must be a non-empty list")
    terms = []
    pos = 0
    for i, e in enumerate(entries):
        name = _get(e, "name", f"{where}[{i}].")
        if name not in OBSERVATION_TERMS:
            raise ContractError(f"contract field '{where}[{i}].name' is {name!r}; known terms: {OBSERVATION_TERMS}")
        sl = _get(e, "slice", f"{where}[{i}].")
        if not (isinstance(sl, list) and len(sl) == 2 and all(isinstance(v, int) for v in sl)):
            raise ContractError(f"contract field '{where}[{i}].slice' must be [start, stop], got {sl!r}")
        start, stop = sl
        width = TERM_WIDTHS[name]
        if start != pos or stop - start != width:
            raise ContractError(
                f"contract field '{where}[{i}]' ({name}) has slice {sl}; expected [{pos}, {pos + width}] "
                f"(terms are contiguous, {name} has {width} entries)"
            )
        scale = _numbers(_get(e, "scale", f"{where}[{i}]."), f"{where}[{i}].scale", width)
        terms.append(ObservationTerm(name, start, stop, scale))
        pos = stop
    if pos != obs_dim:
        raise ContractError(f"contract field '{where}' covers {pos} entries but observation.dim is {obs_dim}")
    names = [t.name for t in terms]
    missing = [n for n in OBSERVATION_TERMS if n not in names]
    if missing or len(set(names)) != len(names):
        raise ContractError(f"contract field '{where}' must name each of {OBSERVATION_TERMS} once, got {names}")
    return tuple(terms)


def _depth(d: dict, inputs: dict[str, tuple[int, ...]]) -> DepthSpec:
    frames = _int(_get(d, "frames", "depth."), "depth.frames")
    height = _int(_get(d, "height", "depth."), "depth.height")
    width = _int(_get(d, "width", "depth."), "depth.width")
    if inputs["depth"] != (frames, height, width):
        raise ContractError(
            f"contract field 'depth' says {frames}x{height}x{width} but input 'depth' has shape {inputs['depth']}"
        )
    pre = _get(d, "preprocess", "depth.")
    kwargs = _get(pre, "kwargs", "depth.preprocess.")
    if not isinstance(kwargs, dict) or set(kwargs) - PREPROCESS_KEYS:
        raise ContractError(
            f"contract field 'depth.preprocess.kwargs' must be an object with keys among {sorted(PREPROCESS_KEYS)}, "
            f"got {kwargs!r}"
        )
    if kwargs.get("hole_fill", "nearest") not in HOLE_FILLS:
        raise ContractError(f"contract field 'depth.preprocess.kwargs.hole_fill' must be one of {HOLE_FILLS}")
    if kwargs.get("interpolation", "area") not in INTERPOLATIONS:
        raise ContractError(
            f"contract field 'depth.preprocess.kwargs.interpolation' must be one of {tuple(INTERPOLATIONS)}"
        )
    for key in ("near", "far"):
        if key in kwargs:
            _number(kwargs[key], f"depth.preprocess.kwargs.{key}")
    if kwargs.get("width") != width or kwargs.get("height") != height:
        raise ContractError(
            f"contract field 'depth.preprocess.kwargs' resizes to {kwargs.get('width')}x{kwargs.get('height')}, "
            f"the graph wants {width}x{height}"
        )
    cam = _get(d, "camera", "depth.")
    raw = _get(d, "raw", "depth.")
    return DepthSpec(
        frames=frames,
        height=height,
        width=width,
        near_m=_number(_get(d, "near_m", "depth."), "depth.near_m"),
        far_m=_number(_get(d, "far_m", "depth."), "depth.far_m", positive=True),
        preprocess=kwargs,
        update_period_steps=_int(_get(d, "update_period_steps", "depth."), "depth.update_period_steps"),
        hfov_deg=_number(_get(cam, "hfov_deg", "depth.camera."), "depth.camera.hfov_deg", positive=True),
        vfov_deg=_number(_get(cam, "vfov_deg", "depth.camera."), "depth.camera.vfov_deg", positive=True),
        pos_offset_m=_numbers(_get(cam, "pos_offset_m", "depth.camera."), "depth.camera.pos_offset_m", 3),  # type: ignore[arg-type]
        pitch_down_deg=_number(_get(cam, "pitch_down_deg", "depth.camera."), "depth.camera.pitch_down_deg"),
        raw_width=_int(_get(raw, "width", "depth.raw."), "depth.raw.width"),
        raw_height=_int(_get(raw, "height", "depth.raw."), "depth.raw.height"),
    )


def parse_contract(data: dict, path: Path | str = "<contract>") -> Contract:
    """Check and parse a contract dict (the content of ``policy.json``)."""
    if not isinstance(data, dict):
        raise ContractError(f"contract must be a JSON object, got {type(data).__name__}")
    fmt = _get(data, "format", "")
    if fmt != CONTRACT_FORMAT:
        raise ContractError(f"contract format is {fmt!r}; this runtime reads {CONTRACT_FORMAT!r}")
    inputs = _io(_get(data, "inputs", ""), "inputs")
    outputs = _io(_get(data, "outputs", ""), "outputs")
    for need in ("obs", "history", "is_first"):
        if need not in inputs:
            raise ContractError(f"contract field 'inputs' lacks '{need}' (has {list(inputs)})")
    for need in ("actions", "history_out"):
        if need not in outputs:
            raise ContractError(f"contract field 'outputs' lacks '{need}' (has {list(outputs)})")
    feedback = dict(_get(data, "feedback", ""))
    for out, inp in feedback.items():
        if out not in outputs or inp not in inputs or outputs[out] != inputs[inp]:
            raise ContractError(
                f"contract field 'feedback' maps output '{out}' {outputs.get(out)} to input '{inp}' {inputs.get(inp)}"
            )
    if feedback.get("history_out") != "history" or set(feedback.values()) - {"history", "memory"}:
        raise ContractError(
            f"contract field 'feedback' must feed 'history_out' to 'history' (and 'memory_out' to 'memory'), "
            f"got {feedback}"
        )
    if "memory" in inputs and feedback.get("memory_out") != "memory":
        raise ContractError("contract has a 'memory' input but 'feedback' does not feed 'memory_out' back to it")
    rates, control, joints, obs = (_get(data, k, "") for k in ("rates", "control", "joints", "observation"))
    names = _get(joints, "names", "joints.")
    if not isinstance(names, list) or not names or not all(isinstance(n, str) and n for n in names):
        raise ContractError(f"contract field 'joints.names' must be a list of joint names, got {names!r}")
    if len(set(names)) != len(names):
        raise ContractError(f"contract field 'joints.names' repeats a name: {names}")
    nj = len(names)
    if outputs["actions"] != (nj,):
        raise ContractError(f"output 'actions' has shape {outputs['actions']} but 'joints.names' lists {nj} joints")
    limits = _get(control, "position_limits", "control.")
    if not isinstance(limits, list) or len(limits) != nj:
        raise ContractError(f"contract field 'control.position_limits' must list {nj} [low, high] pairs")
    pos_limits = tuple(_numbers(lim, f"control.position_limits[{i}]", 2) for i, lim in enumerate(limits))  # type: ignore[misc]
    obs_dim = _int(_get(obs, "dim", "observation."), "observation.dim")
    hist = _int(_get(obs, "history_length", "observation."), "observation.history_length")
    if inputs["obs"] != (obs_dim,):
        raise ContractError(f"input 'obs' has shape {inputs['obs']} but observation.dim is {obs_dim}")
    if inputs["history"] != (hist, obs_dim):
        raise ContractError(f"input 'history' has shape {inputs['history']} but observation is {hist} x {obs_dim}")
    policy_hz = _number(_get(rates, "policy_hz", "rates."), "rates.policy_hz", positive=True)
    pd_hz = _number(_get(rates, "pd_hz", "rates."), "rates.pd_hz", positive=True)
    decimation = _int(_get(rates, "decimation", "rates."), "rates.decimation")
    if abs(pd_hz / policy_hz - decimation) > 1e-6 * decimation:
        raise ContractError(
            f"contract rates disagree: pd_hz / policy_hz = {pd_hz / policy_hz:g}, decimation {decimation}"
        )
    effort = _numbers(_get(control, "effort_limit", "control."), "control.effort_limit", nj)
    if min(effort) <= 0:
        raise ContractError(f"contract field 'control.effort_limit' must be > 0, got {list(effort)}")
    contract = Contract(
        path=Path(path),
        variant=str(_get(data, "variant", "")),
        iteration=data.get("iteration"),
        inputs=inputs,
        outputs=outputs,
        feedback=feedback,
        policy_hz=policy_hz,
        pd_hz=pd_hz,
        decimation=decimation,
        kp=_number(_get(control, "kp", "control."), "control.kp"),
        kd=_number(_get(control, "kd", "control."), "control.kd"),
        action_scale=_number(_get(control, "action_scale", "control."), "control.action_scale", positive=True),
        action_clip=_number(_get(control, "action_clip", "control."), "control.action_clip", positive=True),
        effort_limit=effort,
        position_limits=pos_limits,  # type: ignore[arg-type]
        joint_names=tuple(names),
        default_pos=_numbers(_get(joints, "default_pos", "joints."), "joints.default_pos", nj),
        obs_dim=obs_dim,
        history_length=hist,
        layout=_layout(_get(obs, "layout", "observation."), obs_dim),
        depth=_depth(_get(data, "depth", ""), inputs) if "depth" in inputs else None,
    )
    if nj != TERM_WIDTHS["joint_pos"]:
        raise ContractError(f"contract lists {nj} joints; the observation layout is for 12")
    return contract


def load_contract(path: Path | str) -> Contract:
    """Read and check ``policy.json``; raises ``ContractError`` (a missing or malformed file included)."""
    p = Path(path)
    if not p.is_file():
        raise ContractError(f"contract file {p} does not exist")
    try:
        data = json.loads(p.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ContractError(f"contract file {p} is not readable JSON: {e}") from None
    return parse_contract(data, p)

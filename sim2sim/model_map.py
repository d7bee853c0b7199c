"""Map the contract's joints onto a MuJoCo robot model and check that they mean the same.

Checks, each failing with a :class:`ModelMismatchError` that names what disagrees:

- one free joint (the floating base); gravity along world -z; the base frame x forward, y left (the front
  hips at +x, the left hips at +y);
- every contract joint is one hinge of the model (``<name>``, ``<name>_joint`` or ``<name>Joint``, case-insensitive);
  the model's joint order may differ, the map carries it;
- joint ranges: a range that is the contract's mirrored means an axis of the opposite sign; the default pose
  lies inside every range;
- forward kinematics of the feet against our description (``sim2sim.kinematics``): the foot centres at the
  default pose, and how each joint moves its foot (+-0.3 rad from the default), within 5 mm;
- angular velocity and gravity conventions: ``qvel[3:6]`` of the free joint is the base-frame angular velocity
  (checked against the orientation it integrates to) and a gyro on the base reads the same.

Range differences that are not a mirror are reported as warnings (another model's limits), not errors.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from robot_runtime.contract import Contract
from robot_runtime.observation import projected_gravity
from sim2sim.kinematics import LEGS, reference_feet, split_joint_name

FK_TOLERANCE = 0.005  # m
RANGE_TOLERANCE = 0.02  # rad
PROBE_ANGLE = 0.3  # rad, per-joint perturbation of the FK check


class ModelMismatchError(ValueError):
    """The robot model cannot be driven with the contract as it is; the message names the mismatch."""


@dataclass
class JointMap:
    """Where the contract's joints live in the model; arrays in the contract's joint order.

    Attributes:
        joint_ids, qpos_adr, dof_adr: ``(12,)`` model joint ids, ``qpos`` and ``qvel`` indices.
        base_body: body id of the floating base; base_qpos / base_dof: its free joint's qpos / qvel start.
        foot_geoms: leg -> (body id, geom id or -1) of the foot centre; foot_radius: m (0 without a sphere).
        mjcf_effort_limit: ``(12,)`` N m from the model's actuators (ctrlrange x gear, forcerange, actuatorfrcrange;
            the tightest), NaN where no actuator drives the joint.
        model_order: the model's hinge names in its own order (for the report).
        contract_names: the contract's joint names (the order of the arrays).
        warnings: differences that do not stop a run.
    """

    joint_ids: np.ndarray
    qpos_adr: np.ndarray
    dof_adr: np.ndarray
    base_body: int
    base_qpos: int
    base_dof: int
    foot_geoms: dict[str, tuple[int, int]]
    foot_radius: float
    mjcf_effort_limit: np.ndarray
    model_order: list[str]
    contract_names: tuple[str, ...]
    warnings: list[str] = field(default_factory=list)

    def foot_position(self, data: mujoco.MjData, leg: str) -> np.ndarray:
        """World position (m) of ``leg``'s foot centre."""
        body, geom = self.foot_geoms[leg]
        return (data.geom_xpos[geom] if geom >= 0 else data.xpos[body]).copy()


def _find_joint(model: mujoco.MjModel, name: str) -> int:
    wanted = {name.lower(), f"{name}_joint".lower(), f"{name}joint".lower()}
    hits = [j for j in range(model.njnt) if (model.joint(j).name or "").lower() in wanted]
    if len(hits) != 1:
        return -1 if not hits else -2
    return hits[0]


def _children(model: mujoco.MjModel, body: int) -> list[int]:
    return [b for b in range(model.nbody) if b != body and model.body_parentid[b] == body]


def _foot(model: mujoco.MjModel, knee_body: int) -> tuple[int, int]:
    """The leaf body below the knee and its sphere geom (the foot), or the knee body itself."""
    body = knee_body
    while True:
        kids = _children(model, body)
        if len(kids) != 1:
            break
        body = kids[0]
    spheres = [g for g in range(model.ngeom) if model.geom_bodyid[g] == body and model.geom_type[g] == 2]
    if body == knee_body and not spheres:
        raise ModelMismatchError(f"no foot below knee body {model.body(knee_body).name!r}: no child body or sphere")
    geom = max(spheres, key=lambda g: model.geom_size[g][0]) if spheres else -1
    return body, geom


def _mjcf_effort(model: mujoco.MjModel, joint: int) -> float:
    limits = []
    for a in range(model.nu):
        if model.actuator_trntype[a] != mujoco.mjtTrn.mjTRN_JOINT or model.actuator_trnid[a][0] != joint:
            continue
        gear = abs(model.actuator_gear[a][0])
        if model.actuator_ctrllimited[a]:
            limits.append(np.abs(model.actuator_ctrlrange[a]).max() * gear)
        if model.actuator_forcelimited[a]:
            limits.append(np.abs(model.actuator_forcerange[a]).max())
    if model.jnt_actfrclimited[joint]:
        limits.append(np.abs(model.jnt_actfrcrange[joint]).max())
    return float(min(limits)) if limits else float("nan")


def set_base_pose(model: mujoco.MjModel, data: mujoco.MjData, jm: JointMap, pos, quat_wxyz) -> None:
    """Write the free joint's position (m) and orientation (w, x, y, z)."""
    data.qpos[jm.base_qpos : jm.base_qpos + 3] = pos
    data.qpos[jm.base_qpos + 3 : jm.base_qpos + 7] = quat_wxyz


def _feet_in_base(model, data, jm: JointMap, q: np.ndarray) -> dict[str, np.ndarray]:
    set_base_pose(model, data, jm, (0.0, 0.0, 1.0), (1.0, 0.0, 0.0, 0.0))
    data.qpos[jm.qpos_adr] = q
    mujoco.mj_kinematics(model, data)
    base = data.xpos[jm.base_body].copy()
    rot = data.xmat[jm.base_body].reshape(3, 3)
    return {leg: rot.T @ (jm.foot_position(data, leg) - base) for leg in LEGS}


def _fmt(v: np.ndarray) -> str:
    return "(" + ", ".join(f"{x:+.4f}" for x in v) + ")"


def _check_kinematics(model, jm: JointMap, contract: Contract) -> None:
    data = mujoco.MjData(model)
    names = contract.joint_names
    q0 = np.asarray(contract.default_pos, dtype=np.float64)
    model_feet = _feet_in_base(model, data, jm, q0)
    ref_feet = reference_feet(names, q0)
    for leg in LEGS:
        err = np.abs(model_feet[leg] - ref_feet[leg]).max()
        if err > FK_TOLERANCE:
            raise ModelMismatchError(
                f"{leg} foot at the default pose is at {_fmt(model_feet[leg])} m in the model's base frame, "
                f"{_fmt(ref_feet[leg])} m in our description ({err * 1000:.1f} mm apart)"
            )
    for i, name in enumerate(names):
        leg, _ = split_joint_name(name)
        q = q0.copy()
        q[i] += PROBE_ANGLE
        lo, hi = model.jnt_range[jm.joint_ids[i]] if model.jnt_limited[jm.joint_ids[i]] else (-np.inf, np.inf)
        if q[i] > hi:
            q[i] = q0[i] - PROBE_ANGLE
        moved_model = _feet_in_base(model, data, jm, q)[leg] - model_feet[leg]
        moved_ref = reference_feet(names, q)[leg] - ref_feet[leg]
        if np.abs(moved_model - moved_ref).max() > FK_TOLERANCE:
            q_mirror = q.copy()
            q_mirror[i] = 2 * q0[i] - q[i]
            flipped = np.abs(moved_model - (reference_feet(names, q_mirror)[leg] - ref_feet[leg])).max() <= FK_TOLERANCE
            raise ModelMismatchError(
                f"joint {name} ({model.joint(int(jm.joint_ids[i])).name}): {q[i] - q0[i]:+.1f} rad moves the "
                f"{leg} foot by {_fmt(moved_model)} m in the model, by {_fmt(moved_ref)} m in our description"
                + (" (opposite sign: the axis is flipped)" if flipped else "")
            )


def _check_conventions(model, jm: JointMap) -> None:
    g = model.opt.gravity
    if not (abs(g[0]) < 1e-9 and abs(g[1]) < 1e-9 and g[2] < 0):
        raise ModelMismatchError(f"gravity is {g.tolist()} m/s^2; the contract's projected gravity assumes world -z")
    data = mujoco.MjData(model)
    data.qpos[jm.qpos_adr] = 0.0
    # an orientation with every component, and a base-frame angular velocity
    quat = np.array([0.9, 0.2, -0.3, 0.25])
    quat /= np.linalg.norm(quat)
    set_base_pose(model, data, jm, (0.0, 0.0, 1.0), quat)
    w_body = np.array([0.3, -0.2, 0.5])
    data.qvel[:] = 0.0
    data.qvel[jm.base_dof + 3 : jm.base_dof + 6] = w_body
    mujoco.mj_forward(model, data)
    rot = data.xmat[jm.base_body].reshape(3, 3)
    if np.abs(rot.T @ np.array([0.0, 0.0, -1.0]) - projected_gravity(quat)).max() > 1e-6:
        raise ModelMismatchError("the base body's frame is rotated against its free joint: projected gravity differs")
    dt = 1e-4
    q1 = data.qpos.copy()
    mujoco.mj_integratePos(model, q1, data.qvel, dt)
    r1 = np.zeros(9)
    mujoco.mju_quat2Mat(r1, q1[jm.base_qpos + 3 : jm.base_qpos + 7])
    skew = (rot.T @ r1.reshape(3, 3) - np.eye(3)) / dt
    w_int = np.array([skew[2, 1], skew[0, 2], skew[1, 0]])
    if np.abs(w_int - w_body).max() > 1e-3:
        raise ModelMismatchError(f"free-joint angular velocity {w_body} integrates to {w_int}: not the base frame")
    for s in range(model.nsensor):
        if model.sensor_type[s] != mujoco.mjtSensor.mjSENS_GYRO:
            continue
        site = model.sensor_objid[s]
        if model.site_bodyid[site] != jm.base_body:
            continue
        adr = model.sensor_adr[s]
        reading = data.sensordata[adr : adr + 3]
        if np.abs(reading - w_body).max() > 1e-6:
            raise ModelMismatchError(
                f"gyro on site {model.site(site).name!r} reads {np.round(reading, 4).tolist()} for a base angular "
                f"velocity of {w_body.tolist()} rad/s: the IMU frame is rotated against the base"
            )
    data.qpos[:] = 0.0
    set_base_pose(model, data, jm, (0.0, 0.0, 1.0), (1.0, 0.0, 0.0, 0.0))
    mujoco.mj_kinematics(model, data)
    for name, j in zip(jm.contract_names, jm.joint_ids):
        leg, kind = split_joint_name(name)
        if kind != "HipX":
            continue
        p = data.xanchor[j] - data.xpos[jm.base_body]
        sx = 1.0 if leg[0] == "F" else -1.0
        sy = 1.0 if leg[1] == "L" else -1.0
        if np.sign(p[0]) != sx or np.sign(p[1]) != sy:
            raise ModelMismatchError(
                f"joint {name} sits at {_fmt(p)} m in the base frame: the contract's base frame has x forward "
                "(front legs at +x) and y left (left legs at +y)"
            )


def map_model(model: mujoco.MjModel, contract: Contract) -> JointMap:
    """Map and check; raises :class:`ModelMismatchError` naming the first mismatch."""
    free = [j for j in range(model.njnt) if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_FREE]
    if len(free) != 1:
        raise ModelMismatchError(f"the model has {len(free)} free joints; a floating-base robot has exactly one")
    base_joint = free[0]
    base_body = int(model.jnt_bodyid[base_joint])
    hinges = [model.joint(j).name for j in range(model.njnt) if model.jnt_type[j] == mujoco.mjtJoint.mjJNT_HINGE]
    ids = []
    missing, ambiguous = [], []
    for name in contract.joint_names:
        j = _find_joint(model, name)
        if j == -1:
            missing.append(name)
        elif j == -2:
            ambiguous.append(name)
        elif model.jnt_type[j] != mujoco.mjtJoint.mjJNT_HINGE:
            raise ModelMismatchError(f"joint {name} maps to {model.joint(j).name!r}, which is not a hinge")
        ids.append(j)
    if missing or ambiguous:
        raise ModelMismatchError(
            f"contract joints {missing or ambiguous} {'have no' if missing else 'have several'} matching hinge(s) "
            f"in the model (its hinges: {hinges})"
        )
    ids_a = np.array(ids, dtype=np.int64)
    warnings = []
    for i, name in enumerate(contract.joint_names):
        lo_c, hi_c = contract.position_limits[i]
        q0 = contract.default_pos[i]
        j = ids[i]
        if not model.jnt_limited[j]:
            warnings.append(f"{name}: the model's joint has no range (contract [{lo_c}, {hi_c}] rad)")
            continue
        lo, hi = (float(v) for v in model.jnt_range[j])
        if abs(lo + hi_c) <= RANGE_TOLERANCE and abs(hi + lo_c) <= RANGE_TOLERANCE and abs(lo - lo_c) > RANGE_TOLERANCE:
            raise ModelMismatchError(
                f"joint {name}: the model's range [{lo:.3f}, {hi:.3f}] rad is the contract's [{lo_c}, {hi_c}] "
                "mirrored: the axis has the opposite sign"
            )
        if not lo <= q0 <= hi:
            raise ModelMismatchError(
                f"joint {name}: default {q0} rad is outside the model's range [{lo:.3f}, {hi:.3f}]"
            )
        if max(abs(lo - lo_c), abs(hi - hi_c)) > RANGE_TOLERANCE:
            warnings.append(f"{name}: model range [{lo:.3f}, {hi:.3f}] rad, contract [{lo_c}, {hi_c}] rad")
    feet: dict[str, tuple[int, int]] = {}
    for i, name in enumerate(contract.joint_names):
        leg, kind = split_joint_name(name)
        if kind == "Knee":
            feet[leg] = _foot(model, int(model.jnt_bodyid[ids[i]]))
    radii = [model.geom_size[g][0] for _, g in feet.values() if g >= 0]
    jm = JointMap(
        joint_ids=ids_a,
        qpos_adr=model.jnt_qposadr[ids_a].astype(np.int64),
        dof_adr=model.jnt_dofadr[ids_a].astype(np.int64),
        base_body=base_body,
        base_qpos=int(model.jnt_qposadr[base_joint]),
        base_dof=int(model.jnt_dofadr[base_joint]),
        foot_geoms=feet,
        foot_radius=float(min(radii)) if len(radii) == len(feet) else 0.0,
        mjcf_effort_limit=np.array([_mjcf_effort(model, j) for j in ids]),
        model_order=hinges,
        contract_names=contract.joint_names,
        warnings=warnings,
    )
    _check_conventions(model, jm)
    _check_kinematics(model, jm, contract)
    return jm

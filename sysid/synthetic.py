"""Synthetic stand logs: chirp-and-step targets on every joint, run through a hanging robot whose parameters are set
here (and recorded in the log as ``true_*``).

Two sources: DeepRobotics' MuJoCo model (``../shared/reference/lite3/mjcf/mjcf/Lite3.xml``, free joint removed,
contacts off, the project's PD law at 200 Hz with a zero-order hold over finer MuJoCo steps; its joints get MuJoCo's
own ``armature``, ``damping`` and ``frictionloss``, the latter with a crisp constraint, ``FRICTION_SOLREF_S``), or
the project's Newton description itself (:func:`sysid.rollout.simulate`, the identifiability check: the fitted model
class contains the truth).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sim import lite3
from sysid.hanging import build_hanging_robot, legs_of
from sysid.log import LOG_RATE_HZ, JointLog, validate
from sysid.params import JointParams
from sysid.rollout import CONTROL_DT, simulate

REPO_ROOT = Path(__file__).resolve().parents[1]
REFERENCE_MJCF = REPO_ROOT.parent / "shared" / "reference" / "lite3" / "mjcf" / "mjcf" / "Lite3.xml"

# Excitation half-amplitudes about the standing pose (rad): inside the joint ranges with margin, and below the
# effort limits for the PD's steps (kp 30 N m/rad x 2 x 0.35 rad = 21 N m < 24 N m).
EXCITATION_AMPLITUDE = {"HipX": 0.2, "HipY": 0.35, "Knee": 0.35}

# Time constant (s) of MuJoCo's friction-loss constraint (``solreffriction``). MuJoCo's default, 0.02 s, makes a soft
# friction (a stiff damper near zero speed) that no Coulomb law matches; 2 ms (4 MuJoCo steps) is a crisp Coulomb
# friction with stiction, the real joint's behaviour, and stays stable.
FRICTION_SOLREF_S = 0.002

# Nominal values of the synthetic truth (per joint kind); each joint gets these times a seeded factor in
# [0.8, 1.2] ([0.9, 1.05] for the strength). Armature: a reflected rotor inertia; the knee's reduction is 1.5x the
# hips' (as its effort limit), so about 2.25x their reflected inertia.
NOMINAL_TRUTH = {
    "armature": {"HipX": 0.008, "HipY": 0.008, "Knee": 0.018},
    "damping": {"HipX": 0.06, "HipY": 0.06, "Knee": 0.09},
    "friction": {"HipX": 0.15, "HipY": 0.15, "Knee": 0.22},
    "strength": {"HipX": 0.95, "HipY": 0.95, "Knee": 0.95},
}


def synthetic_truth(joint_names: tuple[str, ...], seed: int) -> JointParams:
    """Per-joint true parameters: ``NOMINAL_TRUTH`` of the joint's kind times a factor in [0.8, 1.2] (seeded)."""
    rng = np.random.default_rng(seed)
    values = {}
    for name, nominal in NOMINAL_TRUTH.items():
        base = np.array([nominal[j.split("_", 1)[1]] for j in joint_names])
        lo, hi = (0.9, 1.05) if name == "strength" else (0.8, 1.2)
        factor = rng.uniform(lo, hi, len(joint_names))
        values[name] = base * factor
    return JointParams.from_dict(values)


def excitation_targets(joint_names: tuple[str, ...], duration: float, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Sample times ``t`` (T,) at 200 Hz and targets (T, J) rad: a logarithmic chirp (0.2 -> 3 Hz, per-joint
    phase) over the first 60 % of ``duration``, then held random steps (every 0.25-0.6 s) over the rest, about the
    standing pose with ``EXCITATION_AMPLITUDE``."""
    if duration < 0.1:
        raise ValueError(f"duration must be >= 0.1 s, got {duration}")
    rng = np.random.default_rng(seed + 1000)
    T = int(round(duration * LOG_RATE_HZ)) + 1
    t = np.arange(T) * CONTROL_DT
    J = len(joint_names)
    centre = np.array([lite3.DEFAULT_JOINT_POS[n.split("_", 1)[1]] for n in joint_names])
    amp = np.array([EXCITATION_AMPLITUDE[n.split("_", 1)[1]] for n in joint_names])
    t_chirp = 0.6 * duration
    f0, f1 = 0.2, 3.0
    k = np.log(f1 / f0) / t_chirp
    phase = rng.uniform(0.0, 2.0 * np.pi, J)
    rate = rng.uniform(0.9, 1.1, J)  # per-joint sweep speed, so the joints do not move in lock-step
    tc = np.minimum(t, t_chirp)[:, None] * rate[None, :]
    fade_in = np.sin(0.5 * np.pi * np.minimum(tc / 0.5, 1.0))  # 0.5 s ramp from the standing pose
    u = fade_in * np.sin(2.0 * np.pi * f0 * (np.exp(k * tc) - 1.0) / k + phase[None, :])
    steps = t >= t_chirp
    for j in range(J):
        level_t = t_chirp
        level = 0.0
        for i in np.flatnonzero(steps):
            if t[i] >= level_t:
                level = rng.uniform(-1.0, 1.0)
                level_t = t[i] + rng.uniform(0.25, 0.6)
            u[i, j] = level
    return t, centre[None, :] + amp[None, :] * u


def _pd_torque(
    q: np.ndarray, qd: np.ndarray, target: np.ndarray, strength: np.ndarray, effort: np.ndarray, kp: float, kd: float
) -> np.ndarray:
    return np.clip(strength * (kp * (target - q) - kd * qd), -effort, effort)


def mujoco_log(
    joint_names: tuple[str, ...],
    true: JointParams,
    t: np.ndarray,
    target: np.ndarray,
    *,
    kp: float,
    kd: float,
    mj_substeps: int = 10,
    xml: str | Path = REFERENCE_MJCF,
) -> JointLog:
    """Run DeepRobotics' MuJoCo model hanging (free joint removed, contacts off) with ``true`` on the logged joints
    and the project's PD law at 200 Hz (zero-order hold over ``mj_substeps`` MuJoCo steps). Joints outside
    ``joint_names`` hold the standing pose with the nominal model. The motors' ``ctrlrange`` is set to the
    project's effort limits (``sim.lite3``) so the same clip applies in both models.

    Raises:
        FileNotFoundError: the reference model is absent.
    """
    import mujoco

    xml = Path(xml)
    if not xml.is_file():
        raise FileNotFoundError(f"DeepRobotics' MuJoCo model not found at {xml} (../shared is absent)")
    spec = mujoco.MjSpec.from_file(str(xml))
    spec.delete(spec.joint("floating_base"))
    spec.option.disableflags |= int(mujoco.mjtDisableBit.mjDSBL_CONTACT)
    spec.option.timestep = CONTROL_DT / mj_substeps
    model = spec.compile()
    data = mujoco.MjData(model)
    all_names = lite3.JOINT_NAMES
    qadr = np.array([model.jnt_qposadr[model.joint(f"{n}_joint").id] for n in all_names])
    vadr = np.array([model.jnt_dofadr[model.joint(f"{n}_joint").id] for n in all_names])
    act = np.array([model.actuator(f"{n}_joint_ctrl").id for n in all_names])
    effort = np.array([lite3.EFFORT_LIMITS[n.split("_", 1)[1]] for n in all_names])
    model.actuator_ctrlrange[act] = np.stack([-effort, effort], axis=1)
    logged = np.array([all_names.index(n) for n in joint_names])
    model.dof_solref[vadr, 0] = FRICTION_SOLREF_S
    strength = np.ones(len(all_names))
    for name, value in true.as_dict().items():
        if name == "strength":
            strength[logged] = value
        else:
            field = {"armature": model.dof_armature, "damping": model.dof_damping, "friction": model.dof_frictionloss}
            field[name][vadr[logged]] = value
    default = np.array([lite3.DEFAULT_JOINT_POS[n.split("_", 1)[1]] for n in all_names])
    full_target = np.tile(default, (len(t), 1))
    full_target[:, logged] = target
    data.qpos[qadr] = default
    mujoco.mj_forward(model, data)
    q = np.empty((len(t), len(all_names)))
    qd = np.empty_like(q)
    for k in range(len(t)):
        q[k], qd[k] = data.qpos[qadr], data.qvel[vadr]
        data.ctrl[act] = _pd_torque(q[k], qd[k], full_target[k], strength, effort, kp, kd)
        mujoco.mj_step(model, data, nstep=mj_substeps)
    log = JointLog(
        joint_names=tuple(joint_names),
        t=t,
        q_target=target,
        q=q[:, logged],
        qd=qd[:, logged],
        true=true,
        meta={"source": f"mujoco:{xml.name}"},
    )
    return validate(log, "synthetic mujoco log")


def newton_log(
    joint_names: tuple[str, ...],
    true: JointParams,
    t: np.ndarray,
    target: np.ndarray,
    *,
    kp: float,
    kd: float,
    substeps: int,
    friction_eps: float,
) -> JointLog:
    """Run the project's own hanging Newton model (``sysid.hanging``) with ``true``: the fitted model class holds
    the truth exactly, so a fit of this log checks identifiability and the optimiser, not model mismatch."""
    legs_of(joint_names)
    robot = build_hanging_robot(joint_names, 1, requires_grad=False)
    q0 = robot.default_q[None, :]
    q, qd = simulate(
        robot,
        true,
        q0,
        np.zeros_like(q0),
        np.asarray(target)[:-1, None, :],
        substeps=substeps,
        kp=kp,
        kd=kd,
        friction_eps=friction_eps,
    )
    log = JointLog(
        joint_names=tuple(joint_names),
        t=t,
        q_target=target,
        q=q[:, 0],
        qd=qd[:, 0],
        true=true,
        meta={"source": "newton:robots/lite3.usd"},
    )
    return validate(log, "synthetic newton log")

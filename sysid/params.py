"""The identified per-joint parameters and their units.

Joint torque model of the hanging robot (every joint ``j``, velocities in rad/s)::

    tau_motor = clip(strength_j (kp (q_target - q) - kd qd), -effort_j, effort_j)   # PD at 200 Hz, held
    tau_joint = tau_motor - damping_j qd - friction_j tanh(qd / eps)               # every physics substep

and ``armature_j`` (kg m^2, reflected rotor inertia) is added to the joint's diagonal of the mass matrix.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np

PARAM_NAMES: tuple[str, ...] = ("armature", "damping", "friction", "strength")
PARAM_UNITS: dict[str, str] = {
    "armature": "kg m^2",
    "damping": "N m s/rad",
    "friction": "N m",
    "strength": "1",
}


@dataclass
class JointParams:
    """Per-joint parameters, each a float64 array ``(J,)`` in the units of ``PARAM_UNITS``."""

    armature: np.ndarray
    damping: np.ndarray
    friction: np.ndarray
    strength: np.ndarray

    def __post_init__(self) -> None:
        arrays = [np.asarray(getattr(self, f.name), dtype=np.float64) for f in fields(self)]
        if len({a.shape for a in arrays}) != 1 or arrays[0].ndim != 1:
            raise ValueError(f"JointParams arrays must share one shape (J,), got {[a.shape for a in arrays]}")
        for f, a in zip(fields(self), arrays):
            if not np.all(np.isfinite(a)) or np.any(a <= 0):
                raise ValueError(f"JointParams.{f.name} must be finite and > 0, got {a}")
            setattr(self, f.name, a)

    @property
    def num_joints(self) -> int:
        return self.armature.shape[0]

    def as_dict(self) -> dict[str, np.ndarray]:
        return {name: getattr(self, name) for name in PARAM_NAMES}

    @classmethod
    def from_dict(cls, values: dict[str, np.ndarray]) -> JointParams:
        return cls(**{name: np.asarray(values[name], dtype=np.float64) for name in PARAM_NAMES})

    @classmethod
    def full(cls, num_joints: int, armature: float, damping: float, friction: float, strength: float) -> JointParams:
        """The same values on every joint."""
        return cls(*(np.full(num_joints, v, dtype=np.float64) for v in (armature, damping, friction, strength)))


def initial_guess(num_joints: int) -> JointParams:
    """The fit's starting point, the same for every log: the description's armature (``sim.lite3``, 0.01 kg m^2),
    modest damping and friction, nominal strength. Nothing is read from the log."""
    from sim.lite3 import lite3_description

    return JointParams.full(num_joints, lite3_description().armature, 0.1, 0.1, 1.0)

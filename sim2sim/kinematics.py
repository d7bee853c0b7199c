"""Forward kinematics of the feet in our own Lite3 description, to check another robot model against it.

The leg chain (``sim/lite3.py``; ``tests/test_sim2sim.py`` checks these numbers against it): base -> HipX joint at
``(sx 0.1745, sy 0.062, 0)``, axis -x; -> HipY joint at ``(0, sy 0.09735, 0)``, axis -y; -> Knee joint at
``(0, 0, -0.20)``, axis -y; -> foot centre at ``(0, 0, -0.21012)``; ``sx`` = +1 front / -1 hind, ``sy`` = +1 left /
-1 right; all frames unrotated at zero joint angles. Joint names are ``<leg>_<kind>`` (``FL_HipX``, ...).
"""

from __future__ import annotations

import numpy as np

LEGS = ("FL", "FR", "HL", "HR")
KINDS = ("HipX", "HipY", "Knee")
HIP_OFFSET = (0.1745, 0.062, 0.0)  # m, base -> HipX joint (signs per leg)
THIGH_OFFSET_Y = 0.09735  # m, HipX -> HipY joint along y (sign per leg)
THIGH_LENGTH = 0.20  # m, HipY -> Knee along -z
SHANK_LENGTH = 0.21012  # m, Knee -> foot centre along -z
AXES = {"HipX": (-1.0, 0.0, 0.0), "HipY": (0.0, -1.0, 0.0), "Knee": (0.0, -1.0, 0.0)}


def axis_rotation(axis: tuple[float, float, float], angle: float) -> np.ndarray:
    """``(3, 3)`` rotation by ``angle`` rad about the unit ``axis`` (Rodrigues)."""
    a = np.asarray(axis, dtype=np.float64)
    k = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    return np.eye(3) + np.sin(angle) * k + (1.0 - np.cos(angle)) * (k @ k)


def split_joint_name(name: str) -> tuple[str, str]:
    """``"FL_HipX"`` -> ``("FL", "HipX")``; ``ValueError`` for a name outside our convention."""
    parts = name.split("_")
    if len(parts) != 2 or parts[0] not in LEGS or parts[1] not in KINDS:
        raise ValueError(f"joint name {name!r} is not <leg>_<kind> with leg in {LEGS} and kind in {KINDS}")
    return parts[0], parts[1]


def reference_foot_position(leg: str, hip_x: float, hip_y: float, knee: float) -> np.ndarray:
    """Foot centre of ``leg`` in the base frame (m), ``(3,)``, for its three joint angles (rad)."""
    sx = 1.0 if leg[0] == "F" else -1.0
    sy = 1.0 if leg[1] == "L" else -1.0
    r1 = axis_rotation(AXES["HipX"], hip_x)
    r2 = r1 @ axis_rotation(AXES["HipY"], hip_y)
    r3 = r2 @ axis_rotation(AXES["Knee"], knee)
    hip = np.array([sx * HIP_OFFSET[0], sy * HIP_OFFSET[1], HIP_OFFSET[2]])
    thigh = hip + r1 @ np.array([0.0, sy * THIGH_OFFSET_Y, 0.0])
    shank = thigh + r2 @ np.array([0.0, 0.0, -THIGH_LENGTH])
    return shank + r3 @ np.array([0.0, 0.0, -SHANK_LENGTH])


def reference_feet(joint_names: tuple[str, ...], q: np.ndarray) -> dict[str, np.ndarray]:
    """Every leg's foot centre (base frame, m) for joint angles ``q`` (rad) in ``joint_names`` order."""
    angles: dict[str, dict[str, float]] = {leg: {} for leg in LEGS}
    for name, v in zip(joint_names, np.asarray(q, dtype=np.float64)):
        leg, kind = split_joint_name(name)
        angles[leg][kind] = float(v)
    out = {}
    for leg, a in angles.items():
        if len(a) != 3:
            raise ValueError(f"leg {leg} needs joints {KINDS}, the names give {sorted(a)}")
        out[leg] = reference_foot_position(leg, a["HipX"], a["HipY"], a["Knee"])
    return out

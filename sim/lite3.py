"""The DeepRobotics Lite3 as a table of facts: our own robot description.

Values are metres, kilograms, kg m^2, radians, N m and rad/s. Body frames follow the manufacturer's
public model (joint frames coincide with child body frames, all unrotated at zero joint angle), so
joint angles here mean the same as on the real robot. ``scripts/build_robot_usd.py`` turns this table
into ``robots/lite3.usd``; ``tests/test_robot_description.py`` checks it against the public URDF.

Canonical joint order (everywhere in the project): FL, FR, HL, HR x (HipX, HipY, Knee).
"""

from __future__ import annotations

from dataclasses import dataclass, field

LEGS: tuple[str, ...] = ("FL", "FR", "HL", "HR")
JOINT_KINDS: tuple[str, ...] = ("HipX", "HipY", "Knee")
JOINT_NAMES: tuple[str, ...] = tuple(f"{leg}_{kind}" for leg in LEGS for kind in JOINT_KINDS)
FOOT_NAMES: tuple[str, ...] = tuple(f"{leg}_foot" for leg in LEGS)
BASE_NAME = "base"


@dataclass(frozen=True)
class Collider:
    """A primitive collision shape in its body's frame.

    ``kind`` is ``box`` (``size`` = full extents x, y, z), ``capsule``/``cylinder`` (``size`` = radius,
    full length of the axis) or ``sphere`` (``size`` = radius,). ``axis`` is the capsule/cylinder axis
    ("X", "Y" or "Z") after rotation by ``pitch`` (radians about the body y axis).
    """

    kind: str
    size: tuple[float, ...]
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    axis: str = "Z"
    pitch: float = 0.0


@dataclass(frozen=True)
class Link:
    """A rigid body: mass (kg), centre of mass (m, body frame), principal inertia (kg m^2, body axes)."""

    name: str
    mass: float
    com: tuple[float, float, float]
    inertia: tuple[float, float, float]
    colliders: tuple[Collider, ...] = ()


@dataclass(frozen=True)
class Joint:
    """A revolute joint (or ``fixed``) placing ``child`` at ``origin`` in the ``parent`` frame.

    ``axis`` is a signed unit axis in the parent/child frame; limits in radians, effort in N m,
    velocity in rad/s.
    """

    name: str
    parent: str
    child: str
    origin: tuple[float, float, float]
    kind: str = "revolute"
    axis: tuple[float, float, float] = (1.0, 0.0, 0.0)
    lower: float = 0.0
    upper: float = 0.0
    effort: float = 0.0
    velocity: float = 0.0


# --- the leg geometry ---------------------------------------------------------------------------
HIP_X_OFFSET = 0.1745  # base -> HipX joint, +x front / -x hind
HIP_Y_OFFSET = 0.062  # base -> HipX joint, +y left / -y right
THIGH_Y_OFFSET = 0.09735  # HipX -> HipY joint along y
THIGH_LENGTH = 0.20  # HipY -> Knee
SHANK_LENGTH = 0.21012  # Knee -> foot centre
FOOT_RADIUS = 0.022
FOOT_MASS = 0.02

EFFORT_LIMITS = {"HipX": 24.0, "HipY": 24.0, "Knee": 36.0}  # N m
VELOCITY_LIMITS = {"HipX": 26.2, "HipY": 26.2, "Knee": 17.3}  # rad/s
POSITION_LIMITS = {"HipX": (-0.523, 0.523), "HipY": (-2.67, 0.314), "Knee": (0.524, 2.792)}  # rad
JOINT_AXES = {"HipX": (-1.0, 0.0, 0.0), "HipY": (0.0, -1.0, 0.0), "Knee": (0.0, -1.0, 0.0)}

# Default standing pose (HipX, HipY, Knee), radians: the paper's (0, -0.8, 1.6). With the HipY/Knee axes
# along -y, HipY = -0.8 swings the thigh backwards-down and Knee = +1.6 folds the shank forward, putting
# the foot under the hip at 0.41 cos(0.8) = 0.286 m below it.
DEFAULT_JOINT_POS = {"HipX": 0.0, "HipY": -0.8, "Knee": 1.6}

# Per-leg centres of mass and inertias of the manufacturer's model (legs are not exact mirrors).
_HIP_COM = {
    "FL": (-0.00601, -0.0066532, 0.00034295),
    "FR": (-0.010579, 0.011358, 0.00048546),
    "HL": (0.010905, -0.012636, 0.001051),
    "HR": (0.010354, 0.011423, 0.00049498),
}
_HIP_INERTIA = {
    "FL": (0.0003949, 0.0004028, 0.0004472),
    "FR": (0.0004472, 0.0004028, 0.0003949),
    "HL": (0.0003949, 0.0004028, 0.0004472),
    "HR": (0.0004472, 0.0004028, 0.0003949),
}
_THIGH_COM = {
    "FL": (-0.0052817, -0.014632, -0.042672),
    "FR": (-0.0039245, 0.025256, -0.025146),
    "HL": (-0.0057137, -0.014631, -0.042453),
    "HR": (-0.0031903, 0.02526, -0.025617),
}
_SHANK_COM_Y = {"FL": -1.4535e-06, "FR": -1.4552e-06, "HL": -1.4558e-06, "HR": -1.4529e-06}


def _leg(leg: str) -> tuple[list[Link], list[Joint]]:
    sx = 1.0 if leg[0] == "F" else -1.0
    sy = 1.0 if leg[1] == "L" else -1.0
    foot_inertia = 0.4 * FOOT_MASS * FOOT_RADIUS**2  # solid sphere (the manufacturer lists zero)
    links = [
        Link(
            f"{leg}_hip",
            0.550,
            _HIP_COM[leg],
            _HIP_INERTIA[leg],
            (Collider("cylinder", (0.04, 0.15), (0.0, sy * 0.05, 0.0), axis="Y"),),
        ),
        Link(
            f"{leg}_thigh",
            0.86,
            _THIGH_COM[leg],
            (0.005736, 0.004960, 0.001436),
            (Collider("box", (0.04, 0.045, 0.2), (-0.015, 0.0, -0.08)),),
        ),
        Link(
            f"{leg}_shank",
            0.153,
            (0.0064794, _SHANK_COM_Y[leg], -0.12157),
            (0.00089039, 0.00090672, 3.1266e-05),
            (
                Collider("capsule", (0.015, 0.12), (0.005, 0.0, -0.03), pitch=-0.2),
                Collider("capsule", (0.015, 0.10), (0.01, 0.0, -0.14), pitch=0.15),
            ),
        ),
        Link(
            f"{leg}_foot",
            FOOT_MASS,
            (0.0, 0.0, 0.0),
            (foot_inertia, foot_inertia, foot_inertia),
            (Collider("sphere", (FOOT_RADIUS,)),),
        ),
    ]
    joints = []
    for kind, parent, child, origin in (
        ("HipX", BASE_NAME, f"{leg}_hip", (sx * HIP_X_OFFSET, sy * HIP_Y_OFFSET, 0.0)),
        ("HipY", f"{leg}_hip", f"{leg}_thigh", (0.0, sy * THIGH_Y_OFFSET, 0.0)),
        ("Knee", f"{leg}_thigh", f"{leg}_shank", (0.0, 0.0, -THIGH_LENGTH)),
    ):
        lo, hi = POSITION_LIMITS[kind]
        joints.append(
            Joint(
                f"{leg}_{kind}",
                parent,
                child,
                origin,
                axis=JOINT_AXES[kind],
                lower=lo,
                upper=hi,
                effort=EFFORT_LIMITS[kind],
                velocity=VELOCITY_LIMITS[kind],
            )
        )
    joints.append(Joint(f"{leg}_ankle", f"{leg}_shank", f"{leg}_foot", (0.0, 0.0, -SHANK_LENGTH), kind="fixed"))
    return links, joints


@dataclass(frozen=True)
class RobotDescription:
    """The whole robot: links (base first, then per leg hip, thigh, shank, foot) and joints."""

    name: str
    links: tuple[Link, ...]
    joints: tuple[Joint, ...]
    default_joint_pos: tuple[float, ...] = field(default=())
    armature: float = 0.01  # kg m^2 reflected rotor inertia per joint (a small, realistic value)

    @property
    def total_mass(self) -> float:
        return sum(link.mass for link in self.links)

    @property
    def revolute_joints(self) -> tuple[Joint, ...]:
        return tuple(j for j in self.joints if j.kind == "revolute")

    def link(self, name: str) -> Link:
        for link in self.links:
            if link.name == name:
                return link
        raise KeyError(f"no link named {name!r}; links are {[link.name for link in self.links]}")


def lite3_description() -> RobotDescription:
    """Build the Lite3 description (17 links, 12 revolute + 4 fixed joints)."""
    links = [
        Link(
            BASE_NAME,
            5.6056,
            (0.0, 0.0, 0.0),
            (0.02456, 0.05518, 0.07016),
            (
                Collider("box", (0.5, 0.1, 0.12), (0.0, 0.0, 0.01)),
                Collider("box", (0.25, 0.2, 0.12), (0.0, 0.0, 0.01)),
            ),
        )
    ]
    joints: list[Joint] = []
    for leg in LEGS:
        leg_links, leg_joints = _leg(leg)
        links += leg_links
        joints += leg_joints
    default = tuple(DEFAULT_JOINT_POS[kind] for _ in LEGS for kind in JOINT_KINDS)
    return RobotDescription("lite3", tuple(links), tuple(joints), default)


def leg_drop(hip_y, knee):
    """Vertical HipY-axis-to-foot-centre distance (m) of a leg with HipX = 0 under a level base, for joint angles
    ``hip_y``, ``knee`` (rad; floats, or torch tensors of one shape): ``L1 cos(a1) + L2 cos(a1 - knee)``,
    ``a1 = -hip_y`` (the thigh angle about +y; the shank adds ``-knee``)."""
    a1 = -hip_y
    a2 = a1 - knee
    if hasattr(a1, "cos"):  # tensors
        return THIGH_LENGTH * a1.cos() + SHANK_LENGTH * a2.cos()
    import math

    return THIGH_LENGTH * math.cos(a1) + SHANK_LENGTH * math.cos(a2)


def standing_base_height(desc: RobotDescription | None = None) -> float:
    """Base height (m) above flat ground with the default pose and the feet touching: hip-to-foot plus radius."""
    return leg_drop(DEFAULT_JOINT_POS["HipY"], DEFAULT_JOINT_POS["Knee"]) + FOOT_RADIUS

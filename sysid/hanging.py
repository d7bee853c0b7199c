"""The Lite3 with its base fixed in the air (a robot on the stand), as a Newton model for ``SolverFeatherstone``.

Built from ``robots/lite3.usd`` with the importer call the env uses (``ModelBuilder.add_usd``), one leg per call
(``ignore_paths`` drops the other legs) with ``floating=False``: each call gives the base welded to the world and one
leg (hip, thigh, shank, foot on its fixed ankle joint), its own 3-dof articulation. With the base fixed the legs do
not interact, so this is exactly the hanging robot's dynamics, split in the cheapest way for Featherstone's dense
mass matrices. ``worlds`` copies of the legs (one per shooting segment) are laid out world after world.

The fixed joints are not collapsed: Newton 1.8's ``ModelBuilder.collapse_fixed_joints`` merges the foot into the
shank with the wrong inertia (the merged tensor keeps the foot's parallel-axis term about the shank's origin, not
about the merged centre of mass: the shank's Ixx/Iyy come out 1.78e-3 instead of 1.03e-3 kg m^2, a knee inertia
error of 7.5e-4 kg m^2, which an identification would absorb into the armature).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import newton
import numpy as np

from sim import lite3
from sim.newton_env.config import DEFAULT_ROBOT_USD


@dataclass(frozen=True)
class HangingRobot:
    """A finalized hanging model and its joint layout.

    ``joint_names`` (J,) are the modelled joints in the model's dof order inside one world; world ``w`` holds dofs
    ``w * J .. w * J + J - 1``. ``effort_limit`` (J,) N m; ``default_q`` (J,) rad, the standing pose.
    """

    model: newton.Model
    joint_names: tuple[str, ...]
    worlds: int
    effort_limit: np.ndarray
    default_q: np.ndarray

    @property
    def num_joints(self) -> int:
        return len(self.joint_names)


def legs_of(joint_names: tuple[str, ...] | list[str]) -> tuple[str, ...]:
    """The legs named by ``joint_names``, which must be whole legs in the canonical order (``sim.lite3``).

    Raises:
        ValueError: a name that is not a Lite3 joint, or joints that are not whole legs in canonical order.
    """
    names = tuple(str(n) for n in joint_names)
    unknown = [n for n in names if n not in lite3.JOINT_NAMES]
    if unknown:
        raise ValueError(f"unknown joint names {unknown}; the Lite3's joints are {list(lite3.JOINT_NAMES)}")
    legs = tuple(dict.fromkeys(n.split("_", 1)[0] for n in names))
    expected = tuple(f"{leg}_{kind}" for leg in lite3.LEGS if leg in legs for kind in lite3.JOINT_KINDS)
    if names != expected:
        raise ValueError(f"joints {list(names)} are not whole legs in the canonical order (expected {list(expected)})")
    return tuple(leg for leg in lite3.LEGS if leg in legs)


def _leg_builder(usd_path: Path, leg: str) -> newton.ModelBuilder:
    others = [other for other in lite3.LEGS if other != leg]
    rb = newton.ModelBuilder()
    rb.add_usd(
        str(usd_path),
        floating=False,
        enable_self_collisions=False,
        ignore_paths=[f".*/{other}_.*" for other in others],
        load_visual_shapes=False,
    )
    names = tuple(
        label.rsplit("/", 1)[-1] for label, t in zip(rb.joint_label, rb.joint_type) if t == newton.JointType.REVOLUTE
    )
    expected = tuple(f"{leg}_{kind}" for kind in lite3.JOINT_KINDS)
    if names != expected:
        raise ValueError(f"{usd_path}: leg {leg} has revolute joints {names}, expected {expected}")
    # The PD law is explicit (sysid.rollout), as in the env: switch off the asset's implicit drives.
    for i in range(len(rb.joint_target_ke)):
        rb.joint_target_ke[i] = 0.0
        rb.joint_target_kd[i] = 0.0
    rb.joint_q[:] = [lite3.DEFAULT_JOINT_POS[kind] for kind in lite3.JOINT_KINDS]
    return rb


def build_hanging_robot(
    joint_names: tuple[str, ...] | list[str] = lite3.JOINT_NAMES,
    worlds: int = 1,
    *,
    usd_path: str | Path = DEFAULT_ROBOT_USD,
    device: str = "cpu",
    requires_grad: bool = True,
) -> HangingRobot:
    """Build the hanging robot for ``joint_names`` (whole legs, canonical order) replicated into ``worlds`` worlds.

    Raises:
        ValueError: bad joint names (see :func:`legs_of`), ``worlds < 1``, or a robot file whose legs differ.
    """
    legs = legs_of(joint_names)
    if worlds < 1:
        raise ValueError(f"worlds must be >= 1, got {worlds}")
    robot = newton.ModelBuilder()
    for leg in legs:
        robot.add_builder(_leg_builder(Path(usd_path), leg))
    builder = newton.ModelBuilder()
    builder.replicate(robot, worlds)
    model = builder.finalize(device=device, requires_grad=requires_grad)
    names = tuple(f"{leg}_{kind}" for leg in legs for kind in lite3.JOINT_KINDS)
    effort = np.array([lite3.EFFORT_LIMITS[n.split("_", 1)[1]] for n in names], dtype=np.float64)
    default = np.array([lite3.DEFAULT_JOINT_POS[n.split("_", 1)[1]] for n in names], dtype=np.float64)
    return HangingRobot(model=model, joint_names=names, worlds=worlds, effort_limit=effort, default_q=default)


def reference_inertials_usd(out_path: str | Path, xml: str | Path) -> Path:
    """Author the project's description (``sim.lite3``) with every link's mass, centre of mass and principal
    inertia taken from a MuJoCo model of the Lite3 (DeepRobotics' MJCF: bodies ``FL_HIP``, ``FL_THIGH``, ...,
    ``TORSO``) and write it to ``out_path``. Kinematics, joints and colliders stay the project's. A diagnostic:
    fitting a MuJoCo log with it separates the inertial mismatch between the two descriptions from the rest.

    Raises:
        FileNotFoundError: ``xml`` is absent. ValueError: a body is missing or has rotated principal axes.
    """
    import dataclasses

    import mujoco

    from sim.robot_usd import author_robot_usd

    xml = Path(xml)
    if not xml.is_file():
        raise FileNotFoundError(f"MuJoCo model not found at {xml}")
    mj = mujoco.MjModel.from_xml_path(str(xml))
    desc = lite3.lite3_description()
    links = []
    for link in desc.links:
        name = "TORSO" if link.name == lite3.BASE_NAME else link.name.upper()
        try:
            body = mj.body(name)
        except KeyError:
            raise ValueError(f"{xml}: no body {name!r} for link {link.name!r}") from None
        if not np.allclose(body.iquat, (1.0, 0.0, 0.0, 0.0)):
            raise ValueError(f"{xml}: body {name} has rotated principal axes {body.iquat}")
        inertia = tuple(float(v) for v in body.inertia)
        if link.name in lite3.FOOT_NAMES and max(inertia) == 0.0:
            inertia = link.inertia  # a point mass: keep the project's tiny sphere inertia (Newton needs I > 0)
        links.append(
            dataclasses.replace(link, mass=float(body.mass[0]), com=tuple(float(v) for v in body.ipos), inertia=inertia)
        )
    return author_robot_usd(dataclasses.replace(desc, links=tuple(links)), out_path)

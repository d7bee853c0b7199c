"""Test scenes around a robot MJCF: the terrain features, their success criteria and the compiled MuJoCo model.

Every scene: the robot spawns at the world origin facing +x; world z is up; the ground is a plane at z = 0. The
MJCF's own world geoms (its floor) are replaced by the scene's, so any robot model gets the same terrain. Terrain
geoms live in one geom group that no robot geom uses (``Scene.terrain_group``): the depth camera sees only them,
as in training (the robot's own legs are not in the training images).

Features (the project's evaluation scenarios, ``evaluation/scenarios.py``, use the same numbers):

- ``flat``: the plane.
- ``step_0.10`` / ``step_0.15`` / ``step_0.20``: from x = 1.5 m the ground rises by 0.10 / 0.15 / 0.20 m.
  Climbed: the base ends beyond x = 2.0 m and at least 0.18 m above the step top.
- ``high_platform``: the same with 0.28 m, near the Lite3's limit.
- ``obstacle``: a 0.4 x 0.6 x 0.6 m box (x by y by z) centred at (2.2, 0). Passed: the base ends beyond
  x = 2.7 m; a contact of the robot with the box counts as a collision.
- ``rough``: smooth random ground (bilinear noise on a 0.2 m grid, 0.05 m cells, heights 0 to 0.08 m) over
  x in [0.5, 6] m, ramped in over 0.5 m at both ends. Passed: the base ends beyond x = 2.5 m (2 m into the patch,
  half the distance of 10 s at 0.5 m/s).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import mujoco
import numpy as np

STEP_EDGE_X = 1.5  # m, start of the steps and the platform
STANDING_CLEARANCE = 0.18  # m, base height above a surface that counts as standing on it
OBSTACLE_CENTRE = (2.2, 0.0)
OBSTACLE_SIZE = (0.4, 0.6, 0.6)  # m, x, y, z
ROUGH_X = (0.5, 6.0)
ROUGH_AMPLITUDE = 0.04  # m, the noise is in [-amplitude, amplitude] around +amplitude
ROUGH_CELL = 0.05  # m, heightfield resolution
FIELD_HALF_WIDTH = 3.0  # m, y extent of steps and rough ground
FIELD_LENGTH = 12.0  # m, x extent of steps / platforms beyond their edge

TERRAIN_RGBA = (0.55, 0.5, 0.42, 1.0)
FEATURE_RGBA = (0.62, 0.48, 0.33, 1.0)


@dataclass(frozen=True)
class SceneSpec:
    """A named scene: its feature and what counts as success.

    Attributes:
        name: the ``--scenes`` name.
        kind: ``flat`` | ``step`` | ``obstacle`` | ``rough``; features of ``step`` and ``obstacle`` lie ahead on the
            +x axis (a turning command never reaches them).
        height: step / platform height, m (0 elsewhere).
        goal_x: base x (m) that counts as passed / climbed; None: no feature to pass (flat).
        goal_z: base z (m) needed at the end as well (on top of a step), or None.
    """

    name: str
    kind: str
    height: float = 0.0
    goal_x: float | None = None
    goal_z: float | None = None

    @property
    def description(self) -> str:
        if self.kind == "step":
            return f"{self.height:.2f} m step at x = {STEP_EDGE_X} m"
        if self.kind == "obstacle":
            return f"{'x'.join(f'{v:g}' for v in OBSTACLE_SIZE)} m box at x = {OBSTACLE_CENTRE[0]} m"
        if self.kind == "rough":
            return f"rough ground 0-{2 * ROUGH_AMPLITUDE:.2f} m over x in {list(ROUGH_X)} m"
        return "flat ground"


def _step(name: str, h: float) -> SceneSpec:
    return SceneSpec(name, "step", h, STEP_EDGE_X + 0.5, h + STANDING_CLEARANCE)


SCENES: dict[str, SceneSpec] = {
    s.name: s
    for s in (
        SceneSpec("flat", "flat"),
        _step("step_0.10", 0.10),
        _step("step_0.15", 0.15),
        _step("step_0.20", 0.20),
        _step("high_platform", 0.28),
        SceneSpec("obstacle", "obstacle", goal_x=OBSTACLE_CENTRE[0] + OBSTACLE_SIZE[0] / 2 + 0.3),
        SceneSpec("rough", "rough", goal_x=2.5),
    )
}


def parse_scenes(text: str) -> list[SceneSpec]:
    """``"flat,step_0.15"`` -> specs; ``"all"`` -> every scene. Raises ``ValueError`` naming an unknown scene."""
    names = [n.strip() for n in text.split(",") if n.strip()]
    if names == ["all"]:
        return list(SCENES.values())
    unknown = [n for n in names if n not in SCENES]
    if unknown or not names:
        raise ValueError(f"unknown scene(s) {unknown or [text]}; known: {', '.join(SCENES)} (or 'all')")
    return [SCENES[n] for n in names]


def rough_heights(rng: np.random.Generator, nx: int, ny: int) -> np.ndarray:
    """``(nx, ny)`` heights in m (x rows, y columns) of the rough patch, before the ramp: bilinear noise in
    ``[0, 2 * ROUGH_AMPLITUDE]`` on a ``0.2`` m grid."""
    k = max(1, int(round(0.2 / ROUGH_CELL)))
    coarse = rng.uniform(-ROUGH_AMPLITUDE, ROUGH_AMPLITUDE, size=(nx // k + 2, ny // k + 2))
    xi, yj = np.arange(nx) / k, np.arange(ny) / k
    i0, j0 = np.floor(xi).astype(int), np.floor(yj).astype(int)
    fx, fy = (xi - i0)[:, None], (yj - j0)[None, :]
    c00, c10 = coarse[i0][:, j0], coarse[i0 + 1][:, j0]
    c01, c11 = coarse[i0][:, j0 + 1], coarse[i0 + 1][:, j0 + 1]
    noise = c00 * (1 - fx) * (1 - fy) + c10 * fx * (1 - fy) + c01 * (1 - fx) * fy + c11 * fx * fy
    return noise + ROUGH_AMPLITUDE


@dataclass
class Scene:
    """A compiled scene.

    Attributes:
        spec: what it is.
        model: the MuJoCo model (robot + terrain).
        terrain_group: geom group of every terrain geom (the depth camera's mask).
        terrain_geoms: ids of the terrain geoms.
        obstacle_geom: id of the obstacle box, or -1.
    """

    spec: SceneSpec
    model: mujoco.MjModel
    terrain_group: int
    terrain_geoms: np.ndarray
    obstacle_geom: int

    def ground_height(self, x: float, y: float) -> float:
        """Terrain top at (x, y), m (steps and the rough patch; the obstacle is not ground)."""
        s = self.spec
        if s.kind == "step":
            return s.height if x >= STEP_EDGE_X else 0.0
        if s.kind == "rough":
            m = self.model
            hid = m.hfield("rough").id
            nrow, ncol = m.hfield_nrow[hid], m.hfield_ncol[hid]
            rx, ry, top, _ = m.hfield_size[hid]
            cx = m.geom_pos[m.geom("rough").id][0]
            u = (x - (cx - rx)) / (2 * rx) * (ncol - 1)
            v = (y + ry) / (2 * ry) * (nrow - 1)
            if not (0 <= u <= ncol - 1 and 0 <= v <= nrow - 1):
                return 0.0
            data = m.hfield_data[m.hfield_adr[hid] : m.hfield_adr[hid] + nrow * ncol].reshape(nrow, ncol)
            return float(data[int(round(v)), int(round(u))] * top)
        return 0.0


def _free_group(spec: mujoco.MjSpec) -> int:
    used = {g.group for b in spec.bodies if b.name != "world" for g in b.geoms}
    for group in range(6):
        if group not in used:
            return group
    raise ValueError("every geom group 0-5 holds robot geoms: no group is free for the terrain")


def build_scene(
    mjcf: Path | str,
    spec: SceneSpec,
    seed: int = 0,
    timestep: float | None = None,
) -> Scene:
    """Load ``mjcf``, replace its world geoms by the scene's terrain and compile.

    Args:
        timestep: physics step in s (None: the MJCF's own).

    Raises:
        ValueError: an unreadable MJCF (MuJoCo's message) or no free geom group.
    """
    try:
        ms = mujoco.MjSpec.from_file(str(mjcf))
    except Exception as e:  # mujoco raises ValueError / its own errors for bad XML or missing meshes
        raise ValueError(f"MJCF {mjcf} cannot be loaded: {str(e).splitlines()[0]}") from None
    for g in list(ms.worldbody.geoms):
        ms.delete(g)
    group = _free_group(ms)
    if timestep is not None:
        ms.option.timestep = float(timestep)
    world = ms.worldbody

    def add(name: str, **kw) -> None:
        world.add_geom(name=name, group=group, contype=1, conaffinity=1, condim=3, **kw)

    add("ground", type=mujoco.mjtGeom.mjGEOM_PLANE, size=[50.0, 50.0, 0.1], rgba=list(TERRAIN_RGBA))
    if spec.kind == "step":
        half = [FIELD_LENGTH / 2, FIELD_HALF_WIDTH, spec.height / 2]
        pos = [STEP_EDGE_X + FIELD_LENGTH / 2, 0.0, spec.height / 2]
        add("step", type=mujoco.mjtGeom.mjGEOM_BOX, size=half, pos=pos, rgba=list(FEATURE_RGBA))
    elif spec.kind == "obstacle":
        sx, sy, sz = OBSTACLE_SIZE
        pos = [OBSTACLE_CENTRE[0], OBSTACLE_CENTRE[1], sz / 2]
        add("obstacle", type=mujoco.mjtGeom.mjGEOM_BOX, size=[sx / 2, sy / 2, sz / 2], pos=pos, rgba=list(FEATURE_RGBA))
    elif spec.kind == "rough":
        x0, x1 = ROUGH_X
        nx = int(round((x1 - x0) / ROUGH_CELL)) + 1
        ny = int(round(2 * FIELD_HALF_WIDTH / ROUGH_CELL)) + 1
        h = rough_heights(np.random.default_rng(seed), nx, ny)
        xs = x0 + np.arange(nx) * ROUGH_CELL
        ramp = np.clip(np.minimum(xs - x0, x1 - xs) / 0.5, 0.0, 1.0)
        h = h * ramp[:, None]  # >= 0, exactly 0 at both ends
        top = float(h.max())
        # MuJoCo's heightfield: rows along y, columns along x, elevation = data * size[2] above the geom, with the
        # data rescaled to [0, 1] at compile time (so size[2] is the top and the minimum must be 0).
        ms.add_hfield(
            name="rough",
            nrow=ny,
            ncol=nx,
            size=[(x1 - x0) / 2, FIELD_HALF_WIDTH, top, 0.05],
            userdata=list((h.T / top).astype(np.float32).ravel()),
        )
        add(
            "rough",
            type=mujoco.mjtGeom.mjGEOM_HFIELD,
            hfieldname="rough",
            pos=[(x0 + x1) / 2, 0.0, 0.0],
            rgba=list(FEATURE_RGBA),
        )
    try:
        model = ms.compile()
    except Exception as e:
        raise ValueError(f"MJCF {mjcf} does not compile into a scene: {str(e).splitlines()[0]}") from None
    terrain = np.array([i for i in range(model.ngeom) if model.geom_bodyid[i] == 0], dtype=np.int64)
    obstacle = model.geom("obstacle").id if spec.kind == "obstacle" else -1
    return Scene(spec, model, group, terrain, obstacle)

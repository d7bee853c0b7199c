"""Terrain orientation in Newton: spheres dropped on an asymmetric heightfield rest at height_at + r.

One MuJoCo-Warp compile on CPU (~1 min); keep this file to this single simulation (run with each collision
pipeline).
"""

import numpy as np
import pytest

wp = pytest.importorskip("warp")
newton = pytest.importorskip("newton")

from terrains import TerrainCfg, add_terrain_to_builder, generate_terrain  # noqa: E402
from terrains.newton_terrain import terrain_to_heightfield  # noqa: E402

R = 0.05


def _asymmetric_terrain():
    """A 2 m tile (+0.5 m border) at 0.05 m; quadrant heights differ so x/y swaps and flips are visible."""
    t = generate_terrain(
        TerrainCfg(num_rows=1, num_cols=1, tile_size=2.0, border_size=0.5, types=("slope",), obstacle_types=(), seed=0)
    )
    hs = t.horizontal_scale
    x = t.origin[0] + np.arange(t.heights.shape[0]) * hs
    y = t.origin[1] + np.arange(t.heights.shape[1]) * hs
    gx, gy = np.meshgrid(x, y, indexing="ij")
    h = np.zeros_like(gx)
    h[(gx >= 1.0) & (gy < 1.0)] = 0.20  # +x / -y quadrant high
    h[(gx < 1.0) & (gy >= 1.0)] = 0.10  # -x / +y quadrant medium
    h[(gx >= 1.0) & (gy >= 1.0)] = 0.05  # +x / +y low step
    h[gx >= 2.2] = 0.30  # a terrace along x (beyond the tile, inside the border)
    t.heights = np.round(h / t.vertical_scale).astype(np.float32) * np.float32(t.vertical_scale)
    return t


def test_heightfield_data_layout():
    t = _asymmetric_terrain()
    hf, centre = terrain_to_heightfield(t)
    nx, ny = t.heights.shape
    assert (hf.nrow, hf.ncol) == (ny, nx)
    lx, ly = t.size
    assert np.isclose(hf.hx, lx / 2) and np.isclose(hf.hy, ly / 2)
    z = hf.min_z + hf.data * (hf.max_z - hf.min_z)
    np.testing.assert_allclose(z, t.heights.T, atol=1e-6)
    assert np.allclose(centre[:2], (t.origin[0] + lx / 2, t.origin[1] + ly / 2))


@pytest.mark.parametrize("collision", ["mujoco", "newton"])
def test_spheres_rest_on_terrain_surface(collision):
    """Both collision pipelines (``SimCfg.collision``) read the heightfield in the same orientation."""
    t = _asymmetric_terrain()
    # Quadrant centres, the terrace, and two spheres 0.05 m from the foot / lip of a step's one-cell ramp
    # (x: 0 -> 0.2 m between x = 0.95 and 1.0; y: 0.2 -> 0.05 m between y = 0.95 and 1.0): a one-cell
    # shift of the grid would put a ramp under them.
    drop_xy = [(0.5, 0.5), (1.5, 0.5), (0.5, 1.5), (1.5, 1.5), (2.35, 1.0), (0.90, 0.5), (1.5, 0.90)]
    with wp.ScopedDevice("cpu"):
        builder = newton.ModelBuilder()
        sid = add_terrain_to_builder(builder, t)
        assert builder.shape_body[sid] == -1 and builder.shape_world[sid] == -1
        bodies = []
        for x, y in drop_xy:
            z0 = float(t.height_at(x, y)) + R + 0.05
            b = builder.add_body(xform=wp.transform(wp.vec3(x, y, z0), wp.quat_identity()))
            builder.add_shape_sphere(body=b, radius=R)
            bodies.append(b)
        model = builder.finalize(device="cpu")
        solver = newton.solvers.SolverMuJoCo(model, use_mujoco_contacts=collision == "mujoco")
        pipeline = newton.CollisionPipeline(model) if collision == "newton" else None
        contacts = pipeline.contacts() if pipeline is not None else None
        s0, s1, control = model.state(), model.state(), model.control()
        newton.eval_fk(model, model.joint_q, model.joint_qd, s0)
        dt = 0.005
        for _ in range(240):  # 1.2 s
            s0.clear_forces()
            if pipeline is not None:
                pipeline.collide(s0, contacts)
            solver.step(s0, s1, control, contacts, dt)
            s0, s1 = s1, s0
        q = s0.body_q.numpy()[bodies]
    expected = t.height_at(np.array([p[0] for p in drop_xy]), np.array([p[1] for p in drop_xy])) + R
    # Spheres stay where dropped (flat spots) and rest on the surface within 5 mm.
    np.testing.assert_allclose(q[:, :2], np.array(drop_xy), atol=0.01)
    np.testing.assert_allclose(q[:, 2], expected, atol=0.005)

"""``sim.newton_env.foot_contacts``: the closed-form sphere / heightfield contacts (``SimCfg.foot_collider =
"sphere_heightfield"``, the default) against hand-computed cases on a step and against Newton's own per-triangle
GJK / MPR contacts on rough ground, and in the env: the robots stand on the heightfield as with Newton's pipeline
colliding the feet."""

import math

import numpy as np
import pytest
import torch
import warp as wp

import newton
from sim.newton_env.foot_contacts import FootHeightfieldContacts

R = 0.022  # sphere radius, m (the Lite3 foot's)
GAP = 0.005  # every shape's contact gap: a pair is detected within 2 x GAP
DX = 0.05  # grid spacing, m


def _model(heights: np.ndarray, centres: np.ndarray) -> newton.Model:
    """One static heightfield (``heights[row, col]``, rows along y, cols along x, centred at the origin) and one
    sphere body per centre."""
    nrow, ncol = heights.shape
    b = newton.ModelBuilder()
    b.rigid_gap = GAP
    zmin, zmax = float(heights.min()), float(heights.max())  # Newton maps the data's own range onto these
    hf = newton.Heightfield(data=heights.astype(np.float32), nrow=nrow, ncol=ncol, hx=DX * (ncol - 1) / 2,
                            hy=DX * (nrow - 1) / 2, min_z=zmin, max_z=zmax)
    b.add_shape_heightfield(xform=wp.transform_identity(), heightfield=hf)
    for c in centres:
        body = b.add_body(xform=wp.transform(wp.vec3(*c), wp.quat_identity()))
        b.add_shape_sphere(body, radius=R)
    return b.finalize(device="cpu")


def _contacts(model: newton.Model, pipeline: bool) -> list[list[tuple[float, np.ndarray]]]:
    """Per sphere, its (separation m, normal) contacts with the heightfield: from Newton's pipeline (``pipeline``)
    or from ``FootHeightfieldContacts``."""
    state = model.state()
    spheres = np.flatnonzero(model.shape_type.numpy() == int(newton.GeoType.SPHERE))
    feet = FootHeightfieldContacts(model, spheres)
    if pipeline:
        collision = newton.CollisionPipeline(model, rigid_contact_max=4096)
        contacts = collision.contacts()
        collision.collide(state, contacts)
    else:
        collision = newton.CollisionPipeline(model, rigid_contact_max=4096,
                                             shape_pairs_filtered=feet.pipeline_shape_pairs())
        contacts = collision.contacts()
        collision.collide(state, contacts)
        n = int(contacts.rigid_contact_count.numpy()[0])
        shapes = np.concatenate([contacts.rigid_contact_shape0.numpy()[:n], contacts.rigid_contact_shape1.numpy()[:n]])
        assert feet.terrain_shape not in shapes, "the pipeline kept a sphere-terrain pair"
        feet.launch(state, contacts)
    n = int(contacts.rigid_contact_count.numpy()[0])
    s0, s1 = contacts.rigid_contact_shape0.numpy()[:n], contacts.rigid_contact_shape1.numpy()[:n]
    p0, p1 = contacts.rigid_contact_point0.numpy()[:n], contacts.rigid_contact_point1.numpy()[:n]
    normal = contacts.rigid_contact_normal.numpy()[:n]
    m0, m1 = contacts.rigid_contact_margin0.numpy()[:n], contacts.rigid_contact_margin1.numpy()[:n]
    body_q, shape_body = state.body_q.numpy(), model.shape_body.numpy()
    out = [[] for _ in spheres]
    for i in range(n):
        if feet.terrain_shape not in (s0[i], s1[i]):
            continue  # sphere-sphere
        sphere = s1[i] if s0[i] == feet.terrain_shape else s0[i]
        sign = 1.0 if s0[i] == feet.terrain_shape else -1.0  # normals point from shape0 to shape1
        X = body_q[shape_body[sphere]]
        # point1 is in the sphere body's frame (its translation only: identity rotations here)
        b_world = p1[i] + X[:3] if s0[i] == feet.terrain_shape else p0[i] + X[:3]
        a_world = p0[i] if s0[i] == feet.terrain_shape else p1[i]
        sep = float(np.dot(b_world - a_world, sign * normal[i]) - m0[i] - m1[i])
        out[int(np.searchsorted(spheres, sphere))].append((sep, sign * normal[i]))
    return out


def _step_heights() -> np.ndarray:
    """A 0.1 m step up at x = 0 (the riser spans the cell x in [-0.05, 0]), 1 m x 0.5 m."""
    ncol, nrow = 21, 11
    x = -0.5 + DX * np.arange(ncol)
    return np.tile(np.where(x >= -1e-9, 0.1, 0.0), (nrow, 1))


def test_flat_ground_gives_one_face_contact_within_the_gap():
    centres = np.array([[-0.3, 0.0, R + 0.003], [-0.27, 0.02, R + 0.003], [-0.3, 0.05, R + 0.02],
                        [-0.3, -0.05, -0.01]])
    got = _contacts(_model(_step_heights(), centres), pipeline=False)
    for i in (0, 1):  # 3 mm above: one contact (not one per neighbouring triangle), straight up
        assert len(got[i]) == 1, got[i]
        sep, n = got[i][0]
        assert sep == pytest.approx(0.003, abs=1e-5) and n == pytest.approx([0, 0, 1], abs=1e-5)
    assert got[2] == []  # 20 mm above: beyond the pair's 10 mm gap
    (sep, n), = got[3]  # centre 10 mm under the surface: pushed up, a radius + 10 mm deep
    assert sep == pytest.approx(-0.01 - R, abs=1e-5) and n == pytest.approx([0, 0, 1], abs=1e-5)


def test_step_corner_gives_tread_and_riser_contacts():
    riser_n = np.array([-2.0, 0.0, 1.0]) / math.sqrt(5.0)  # the riser rises 0.1 m over one 0.05 m cell
    # centre 2 mm above the tread and 2 mm in front of the riser's plane (z = 2 (x + 0.05))
    z = R + 0.002
    x = (z - (R + 0.002) * math.sqrt(5.0)) / 2.0 - 0.05
    got = _contacts(_model(_step_heights(), np.array([[x, 0.0, z]])), pipeline=False)[0]
    assert len(got) == 2, got
    normals = sorted((n for _, n in got), key=lambda n: n[0])
    assert normals[0] == pytest.approx(riser_n, abs=1e-4) and normals[1] == pytest.approx([0, 0, 1], abs=1e-4)
    assert [s for s, _ in got] == pytest.approx([0.002, 0.002], abs=1e-5)


def test_closest_contact_matches_newtons_gjk_on_rough_ground():
    rng = np.random.default_rng(0)
    heights = rng.uniform(0.0, 0.03, size=(13, 17))
    nrow, ncol = heights.shape
    hx, hy = DX * (ncol - 1) / 2, DX * (nrow - 1) / 2
    xy = np.column_stack([rng.uniform(-hx + 0.1, hx - 0.1, 40), rng.uniform(-hy + 0.1, hy - 0.1, 40)])
    # height of Newton's triangulated surface (cells split along p00 -> p11) under each centre
    fx, fy = (xy[:, 0] + hx) / DX, (xy[:, 1] + hy) / DX
    c, r = np.floor(fx).astype(int), np.floor(fy).astype(int)
    u, v = fx - c, fy - r
    h00, h10, h01, h11 = heights[r, c], heights[r, c + 1], heights[r + 1, c], heights[r + 1, c + 1]
    surface = np.where(u >= v, h00 + u * (h10 - h00) + v * (h11 - h10), h00 + v * (h01 - h00) + u * (h11 - h01))
    centres = np.column_stack([xy, surface + R + rng.uniform(-0.004, 0.006, 40)])
    model = _model(heights, centres)
    ours, newtons = _contacts(model, pipeline=False), _contacts(model, pipeline=True)
    compared = 0
    for i, (a, b) in enumerate(zip(ours, newtons)):
        assert bool(a) == bool(b), f"sphere {i}: ours {a}, Newton's {b}"
        if not a:
            continue
        sep_a, n_a = min(a, key=lambda t: t[0])
        sep_b, n_b = min(b, key=lambda t: t[0])
        assert sep_a == pytest.approx(sep_b, abs=2e-4), f"sphere {i}: closest separation {sep_a} vs Newton's {sep_b}"
        assert np.dot(n_a, n_b) > 0.99, f"sphere {i}: normal {n_a} vs Newton's {n_b}"
        assert len(a) <= 3
        compared += 1
    assert compared >= 30


def test_bad_models_are_refused():
    model = _model(_step_heights(), np.array([[0.0, 0.0, 0.3]]))
    with pytest.raises(ValueError, match="not spheres"):
        FootHeightfieldContacts(model, np.array([0]))  # shape 0 is the heightfield
    b = newton.ModelBuilder()
    b.add_ground_plane()
    b.add_shape_sphere(b.add_body(), radius=R)
    with pytest.raises(ValueError, match="one static heightfield"):
        FootHeightfieldContacts(b.finalize(device="cpu"), np.array([1]))

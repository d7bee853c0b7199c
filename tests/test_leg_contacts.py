"""``sim.newton_env.leg_contacts``: the closed-form sphere and capsule / heightfield contacts (``SimCfg.leg_collider =
"analytic"``, the default) against hand-computed cases on a step and a ridge and against Newton's own per-triangle
GJK / MPR contacts on rough ground (the env's standing robots: tests/test_collision_pipeline.py)."""

import math

import newton
import numpy as np
import pytest
import warp as wp

from sim.newton_env.leg_contacts import LegHeightfieldContacts

R = 0.022  # sphere radius, m (the Lite3 foot's)
CR, CH = 0.015, 0.06  # capsule radius and half length, m (a Lite3 shank capsule's)
GAP = 0.005  # every shape's contact gap: a pair is detected within 2 x GAP
DX = 0.05  # grid spacing, m


def _rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate ``v`` by the unit quaternion ``q`` = (x, y, z, w)."""
    u, w = q[:3], q[3]
    return v + 2.0 * np.cross(u, np.cross(u, v) + w * v)


def _axis_quat(axis, angle: float) -> tuple[float, float, float, float]:
    axis = np.asarray(axis, dtype=float) / np.linalg.norm(axis)
    return (*(axis * math.sin(angle / 2)), math.cos(angle / 2))


def _model(heights: np.ndarray, shapes: list[tuple]) -> newton.Model:
    """One static heightfield (``heights[row, col]``, rows along y, cols along x, centred at the origin) and one body
    per ``(kind, position, quaternion xyzw)``, kind "sphere" (radius R) or "capsule" (CR, CH, along the body's z)."""
    nrow, ncol = heights.shape
    b = newton.ModelBuilder()
    b.rigid_gap = GAP
    zmin, zmax = float(heights.min()), float(heights.max())  # Newton maps the data's own range onto these
    hf = newton.Heightfield(
        data=heights.astype(np.float32),
        nrow=nrow,
        ncol=ncol,
        hx=DX * (ncol - 1) / 2,
        hy=DX * (nrow - 1) / 2,
        min_z=zmin,
        max_z=zmax,
    )
    b.add_shape_heightfield(xform=wp.transform_identity(), heightfield=hf)
    for kind, pos, quat in shapes:
        body = b.add_body(xform=wp.transform(wp.vec3(*pos), wp.quat(*quat)))
        if kind == "sphere":
            b.add_shape_sphere(body, radius=R)
        else:
            b.add_shape_capsule(body, radius=CR, half_height=CH)
    return b.finalize(device="cpu")


def _contacts(model: newton.Model, pipeline: bool) -> list[list[tuple[float, np.ndarray, np.ndarray]]]:
    """Per body shape, its (separation m, normal terrain -> shape, terrain point) contacts with the heightfield: from
    Newton's pipeline (``pipeline``) or from ``LegHeightfieldContacts``."""
    state = model.state()
    types = model.shape_type.numpy()
    mine = np.flatnonzero((types == int(newton.GeoType.SPHERE)) | (types == int(newton.GeoType.CAPSULE)))
    legs = LegHeightfieldContacts(model, mine)
    if pipeline:
        collision = newton.CollisionPipeline(model, rigid_contact_max=4096)
        contacts = collision.contacts()
        collision.collide(state, contacts)
    else:
        collision = newton.CollisionPipeline(
            model, rigid_contact_max=4096, shape_pairs_filtered=legs.pipeline_shape_pairs()
        )
        contacts = collision.contacts()
        collision.collide(state, contacts)
        n = int(contacts.rigid_contact_count.numpy()[0])
        shapes = np.concatenate([contacts.rigid_contact_shape0.numpy()[:n], contacts.rigid_contact_shape1.numpy()[:n]])
        assert legs.terrain_shape not in shapes, "the pipeline kept a shape-terrain pair"
        legs.launch(state, contacts)
    n = int(contacts.rigid_contact_count.numpy()[0])
    s0, s1 = contacts.rigid_contact_shape0.numpy()[:n], contacts.rigid_contact_shape1.numpy()[:n]
    p0, p1 = contacts.rigid_contact_point0.numpy()[:n], contacts.rigid_contact_point1.numpy()[:n]
    normal = contacts.rigid_contact_normal.numpy()[:n]
    m0, m1 = contacts.rigid_contact_margin0.numpy()[:n], contacts.rigid_contact_margin1.numpy()[:n]
    body_q, shape_body = state.body_q.numpy(), model.shape_body.numpy()
    out = [[] for _ in mine]
    t = legs.terrain_shape
    for i in range(n):
        if t not in (s0[i], s1[i]):
            continue  # shape-shape
        first = s0[i] == t  # normals point from shape0 to shape1
        shape, sign = (s1[i], 1.0) if first else (s0[i], -1.0)
        X = body_q[shape_body[shape]]
        local, terrain_point = (p1[i], p0[i]) if first else (p0[i], p1[i])
        core = X[:3] + _rotate(X[3:], local)
        sep = float(np.dot(core - terrain_point, sign * normal[i]) - m0[i] - m1[i])
        out[int(np.searchsorted(mine, shape))].append((sep, sign * normal[i], terrain_point))
    return out


def _step_heights() -> np.ndarray:
    """A 0.1 m step up at x = 0 (the riser spans the cell x in [-0.05, 0]), 1 m x 0.5 m."""
    ncol, nrow = 21, 11
    x = -0.5 + DX * np.arange(ncol)
    return np.tile(np.where(x >= -1e-9, 0.1, 0.0), (nrow, 1))


UP = (0.0, 0.0, 0.0, 1.0)
ALONG_X = _axis_quat((0, 1, 0), math.pi / 2)  # a capsule's z axis along world x


def test_flat_ground_gives_one_face_contact_per_sphere_within_the_gap():
    shapes = [
        ("sphere", (-0.3, 0.0, R + 0.003), UP),
        ("sphere", (-0.2, 0.02, R + 0.003), UP),
        ("sphere", (-0.4, 0.15, R + 0.02), UP),
        ("sphere", (-0.3, -0.15, -0.01), UP),
    ]
    got = _contacts(_model(_step_heights(), shapes), pipeline=False)
    for i in (0, 1):  # 3 mm above: one contact (not one per neighbouring triangle), straight up
        assert len(got[i]) == 1, got[i]
        sep, n, _ = got[i][0]
        assert sep == pytest.approx(0.003, abs=1e-5) and n == pytest.approx([0, 0, 1], abs=1e-5)
    assert got[2] == []  # 20 mm above: beyond the pair's 10 mm gap
    ((sep, n, _),) = got[3]  # centre 10 mm under the surface: pushed up, a radius + 10 mm deep
    assert sep == pytest.approx(-0.01 - R, abs=1e-5) and n == pytest.approx([0, 0, 1], abs=1e-5)


def test_step_corner_gives_tread_and_riser_contacts():
    riser_n = np.array([-2.0, 0.0, 1.0]) / math.sqrt(5.0)  # the riser rises 0.1 m over one 0.05 m cell
    # centre 2 mm above the tread and 2 mm in front of the riser's plane (z = 2 (x + 0.05))
    z = R + 0.002
    x = (z - (R + 0.002) * math.sqrt(5.0)) / 2.0 - 0.05
    got = _contacts(_model(_step_heights(), [("sphere", (x, 0.0, z), UP)]), pipeline=False)[0]
    assert len(got) == 2, got
    normals = sorted((n for _, n, _ in got), key=lambda n: n[0])
    assert normals[0] == pytest.approx(riser_n, abs=1e-4) and normals[1] == pytest.approx([0, 0, 1], abs=1e-4)
    assert [s for s, _, _ in got] == pytest.approx([0.002, 0.002], abs=1e-5)


def test_capsule_lying_on_flat_ground_stands_on_both_ends():
    got = _contacts(_model(_step_heights(), [("capsule", (-0.3, 0.0, CR + 0.003), ALONG_X)]), pipeline=False)[0]
    assert len(got) == 2, got
    assert [s for s, _, _ in got] == pytest.approx([0.003, 0.003], abs=1e-5)
    assert all(n == pytest.approx([0, 0, 1], abs=1e-5) for _, n, _ in got)
    xs = sorted(p[0] for _, _, p in got)
    assert xs == pytest.approx([-0.3 - CH, -0.3 + CH], abs=1e-5)  # under the two ends


def test_capsule_across_a_ridge_touches_its_middle():
    heights = np.zeros((11, 21))
    heights[:, 10] = 0.05  # a ridge along y at x = 0, 45 deg flanks; the capsule's ends hang 5 cm above the floor
    got = _contacts(_model(heights, [("capsule", (0.0, 0.01, 0.05 + CR + 0.003), ALONG_X)]), pipeline=False)[0]
    assert len(got) == 1, got
    sep, n, p = got[0]
    assert sep == pytest.approx(0.003, abs=1e-5) and n == pytest.approx([0, 0, 1], abs=1e-4)
    assert p == pytest.approx([0.0, 0.01, 0.05], abs=1e-5)
    # tilted 20 deg about y, its segment dips towards the ridge's flank: a contact along that flank's normal
    tilt = _axis_quat((0, 1, 0), math.pi / 2 + math.radians(20))
    got = _contacts(_model(heights, [("capsule", (0.02, 0.01, 0.05 + CR + 0.002), tilt)]), pipeline=False)[0]
    newton_got = _contacts(_model(heights, [("capsule", (0.02, 0.01, 0.05 + CR + 0.002), tilt)]), pipeline=True)[0]
    assert got and newton_got
    assert min(s for s, _, _ in got) == pytest.approx(min(s for s, _, _ in newton_got), abs=2e-4)


@pytest.mark.parametrize("kind", ["sphere", "capsule"])
def test_closest_contact_matches_newtons_gjk_on_rough_ground(kind):
    rng = np.random.default_rng(0)
    heights = rng.uniform(0.0, 0.03, size=(13, 17))
    nrow, ncol = heights.shape
    hx, hy = DX * (ncol - 1) / 2, DX * (nrow - 1) / 2
    count = 40
    xy = np.column_stack([rng.uniform(-hx + 0.15, hx - 0.15, count), rng.uniform(-hy + 0.15, hy - 0.15, count)])
    # a sphere's centre / a capsule's lower end 4 mm in to 6 mm above the surface under it (Newton's triangulation:
    # cells split along p00 -> p11)
    quats = [UP] * count
    offsets = np.zeros((count, 3))
    if kind == "capsule":  # random tilts, from lying flat to 60 deg up, random headings
        for i in range(count):
            yaw, tilt = rng.uniform(0, 2 * math.pi), rng.uniform(math.radians(30), math.radians(90))
            quats[i] = _axis_quat((-math.sin(yaw), math.cos(yaw), 0.0), tilt)
            offsets[i] = _rotate(np.asarray(quats[i]), np.array([0.0, 0.0, CH]))  # centre - lower end
            if offsets[i, 2] < 0:
                offsets[i] = -offsets[i]
    low = xy - offsets[:, :2]
    fx, fy = (low[:, 0] + hx) / DX, (low[:, 1] + hy) / DX
    c, r = np.floor(fx).astype(int), np.floor(fy).astype(int)
    u, v = fx - c, fy - r
    h00, h10, h01, h11 = heights[r, c], heights[r, c + 1], heights[r + 1, c], heights[r + 1, c + 1]
    surface = np.where(u >= v, h00 + u * (h10 - h00) + v * (h11 - h10), h00 + v * (h01 - h00) + u * (h11 - h01))
    radius = R if kind == "sphere" else CR
    z = surface + radius + rng.uniform(-0.004, 0.006, count) + offsets[:, 2]
    shapes = [(kind, (xy[i, 0], xy[i, 1], z[i]), quats[i]) for i in range(count)]
    model = _model(heights, shapes)
    ours, newtons = _contacts(model, pipeline=False), _contacts(model, pipeline=True)
    compared = penetrating = 0
    for i, (a, b) in enumerate(zip(ours, newtons)):
        if not a or not b:  # one of them only within the gap: then the other's closest is near its edge
            closest = min(s for s, _, _ in (a or b))
            assert closest > 2 * GAP - 1e-3, f"{kind} {i}: ours {a}, Newton's {b}"
            continue
        sep_a, n_a, _ = min(a, key=lambda t: t[0])
        sep_b, n_b, _ = min(b, key=lambda t: t[0])
        assert sep_a == pytest.approx(sep_b, abs=3e-4), f"{kind} {i}: closest separation {sep_a} vs Newton's {sep_b}"
        if sep_b > -1e-3:  # touching or apart: one closest point; deeper, the direction depends on the method
            assert np.dot(n_a, n_b) > 0.98, f"{kind} {i}: normal {n_a} vs Newton's {n_b}"
        else:
            penetrating += 1
        assert len(a) <= (3 if kind == "sphere" else 7)
        compared += 1
    assert compared >= 30 and 0 < penetrating < compared


def test_bad_models_are_refused():
    model = _model(_step_heights(), [("sphere", (0.0, 0.0, 0.3), UP)])
    with pytest.raises(ValueError, match="neither spheres nor capsules"):
        LegHeightfieldContacts(model, np.array([0]))  # shape 0 is the heightfield
    b = newton.ModelBuilder()
    b.add_ground_plane()
    b.add_shape_sphere(b.add_body(), radius=R)
    with pytest.raises(ValueError, match="one static heightfield"):
        LegHeightfieldContacts(b.finalize(device="cpu"), np.array([1]))

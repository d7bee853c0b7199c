"""Terrain geometry measured from the heightfield against the parameter table; mesh/heightfield agreement;
determinism; obstacles (more in test_terrain_obstacles.py) and spawn areas; bad input."""

import numpy as np
import pytest

from terrains import PARAM_TABLE, TERRAIN_TYPES, TerrainCfg, check_type_name, generate_terrain

HS, VS, TILE = 0.05, 0.005, 4.0
LEVELS = (0.0, 0.5, 1.0)


@pytest.fixture(scope="module")
def flat_cfg():
    # 3 rows (d = 0, 0.5, 1) x 8 columns: stairs and slope get two columns (up, down); no obstacles.
    return TerrainCfg(
        num_rows=3,
        num_cols=8,
        tile_size=TILE,
        horizontal_scale=HS,
        vertical_scale=VS,
        border_size=1.0,
        type_proportions=(2, 1, 1, 2, 1, 1),
        obstacle_types=(),
        seed=3,
    )


@pytest.fixture(scope="module")
def terrain(flat_cfg):
    return generate_terrain(flat_cfg)


def _table(t, name, d):
    return PARAM_TABLE[t][name].at(d)


def _cols(terrain, t):
    return [c for c, name in enumerate(terrain.tile_type_names) if name == t]


def _profile_x(terrain, r, c):
    """Heights along x through the tile centre, the tile's own samples plus the shared far edge."""
    i0, i1, j0, _ = terrain.tile_index_range(r, c)
    return terrain.heights[i0 : i1 + 1, j0 + terrain.tile_cells // 2].astype(np.float64)


def _runs(mask):
    """(start, length) of runs of True."""
    m = np.concatenate([[False], mask, [False]]).astype(np.int8)
    d = np.diff(m)
    starts, ends = np.flatnonzero(d == 1), np.flatnonzero(d == -1)
    return list(zip(starts, ends - starts))


def test_layout(terrain, flat_cfg):
    n = flat_cfg.tile_cells
    assert terrain.heights.dtype == np.float32
    assert terrain.heights.shape == (3 * n + 2 * 20 + 1, 8 * n + 2 * 20 + 1)
    assert terrain.size == pytest.approx((3 * TILE + 2.0, 8 * TILE + 2.0))
    assert terrain.origin == pytest.approx((-1.0, -1.0))
    assert terrain.tile_type_names == ["stairs", "stairs", "platforms", "rough", "slope", "slope", "gaps", "walls"]
    assert terrain.tile_type_ids.dtype == np.int64
    assert [TERRAIN_TYPES[i] for i in terrain.tile_type_ids] == terrain.tile_type_names
    np.testing.assert_allclose(terrain.tile_difficulty, LEVELS)
    # Every height is a whole number of quanta; the border is flat at 0.
    q = terrain.heights / VS
    np.testing.assert_allclose(q, np.round(q), atol=1e-3)
    b = terrain.border_cells
    assert np.all(terrain.heights[:b] == 0) and np.all(terrain.heights[:, -b:] == 0)
    # Spawn points: tile centres on the surface, on a flat square of spawn.clear_size.
    half = int(round(PARAM_TABLE["spawn"]["clear_size"].easy / 2 / HS))
    for r in range(3):
        for c in range(8):
            x, y, z = terrain.tile_origins[r, c]
            assert (x, y) == pytest.approx(((r + 0.5) * TILE, (c + 0.5) * TILE))
            assert z == pytest.approx(float(terrain.height_at(x, y)), abs=1e-6)
            i0, _, j0, _ = terrain.tile_index_range(r, c)
            ic, jc = i0 + n // 2, j0 + n // 2
            pad = terrain.heights[ic - half : ic + half + 1, jc - half : jc + half + 1]
            assert np.all(pad == pad[0, 0]), (r, c)


@pytest.mark.parametrize("r", range(3))
def test_stairs_risers_and_treads(terrain, r):
    d = LEVELS[r]
    sh, sw = _table("stairs", "step_height", d), _table("stairs", "step_width", d)
    directions = []
    for c in _cols(terrain, "stairs"):
        p = _profile_x(terrain, r, c)
        diffs = np.diff(p)
        risers = np.flatnonzero(np.abs(diffs) > VS / 2)
        assert len(risers) >= 4
        # Sharp risers: every height change is one full step, within one height quantum of the table.
        assert np.all(np.abs(np.abs(diffs[risers]) - sh) <= VS + 1e-9), diffs[risers]
        # Treads between risers on the same side are step_width deep (within one cell).
        half = len(p) // 2
        for side in (risers[risers < half], risers[risers >= half]):
            treads = np.diff(side)[:-1] if side[0] < half else np.diff(side)[1:]
            assert len(treads) >= 1
            assert np.all(np.abs(treads * HS - sw) <= HS / 2 + 1e-9), treads * HS
        # Edge at 0 (connects to neighbours), the centre below (up) or above (down) it.
        assert p[0] == 0 and p[-1] == 0
        centre = p[len(p) // 2]
        directions.append(terrain.tile_params[r][c]["direction"])
        assert (centre < 0) if directions[-1] == "up" else (centre > 0)
        steps = terrain.tile_params[r][c]["num_steps"]
        assert abs(abs(centre) - steps * sh) <= steps * VS
    assert sorted(directions) == ["down", "up"]


@pytest.mark.parametrize("r", range(3))
def test_platform_heights(terrain, r):
    d = LEVELS[r]
    (c,) = _cols(terrain, "platforms")
    h = terrain.tile_heights(r, c).astype(np.float64)
    levels = np.unique(np.round(h / VS)) * VS
    assert len(levels) == 2 and levels[0] == 0
    assert abs(levels[1] - _table("platforms", "platform_height", d)) <= VS
    # Sharp edges: neighbouring samples differ by 0 or one full block height.
    for diff in (np.diff(h, axis=0), np.diff(h, axis=1)):
        assert np.all(np.isclose(np.abs(diff), 0) | np.isclose(np.abs(diff), levels[1]))
    # A block sits in the lane ahead of the spawn (+x).
    assert _profile_x(terrain, r, c)[terrain.tile_cells // 2 :].max() == pytest.approx(levels[1])


@pytest.mark.parametrize("r", range(3))
def test_gap_widths(terrain, r):
    d = LEVELS[r]
    (c,) = _cols(terrain, "gaps")
    p = _profile_x(terrain, r, c)
    depth = _table("gaps", "gap_depth", d)
    runs = _runs(p < -depth / 2)
    assert len(runs) >= 2
    for _, length in runs:  # width at half depth = bottom samples x hs (one-cell edges)
        assert abs(length * HS - _table("gaps", "gap_width", d)) <= HS / 2 + 1e-9
    assert set(np.round(p / VS).astype(int)) <= {0, int(round(-depth / VS))}
    # Trenches run across the walking direction: constant along y over the tile.
    i0, i1, j0, j1 = terrain.tile_index_range(r, c)
    tile = terrain.heights[i0:i1, j0:j1]
    assert np.all(tile == tile[:, :1])


@pytest.mark.parametrize("r", range(3))
def test_wall_heights_and_corridor(terrain, r):
    d = LEVELS[r]
    (c,) = _cols(terrain, "walls")
    p = _profile_x(terrain, r, c)
    up = np.abs(np.diff(p)) > VS / 2
    assert up.sum() >= 4  # at least two cross walls: up and down edges each
    assert abs(p.max() - _table("walls", "wall_height", d)) <= VS
    assert set(np.round(p / VS).astype(int)) <= {0, int(round(p.max() / VS))}
    # Corridor: across y at the tile edge (away from the spawn bay), clear width between the side walls.
    i0, _, j0, j1 = terrain.tile_index_range(r, c)
    across = terrain.heights[i0 + 1, j0 : j1 + 1]
    side = _table("walls", "side_wall_height", d)
    walls = _runs(np.abs(across - side) <= VS)
    assert len(walls) == 2
    clear = walls[1][0] - (walls[0][0] + walls[0][1])
    assert abs(clear * HS - _table("walls", "corridor_width", d)) <= HS / 2 + 1e-9


@pytest.mark.parametrize("r", range(3))
def test_slope_angle(terrain, r):
    d = LEVELS[r]
    deg = _table("slope", "slope_deg", d)
    for c in _cols(terrain, "slope"):
        p = _profile_x(terrain, r, c)
        n = len(p) - 1
        k = int(round((TILE / 2 - _table("slope", "platform_size", d) / 2) / HS))  # sloped samples per side
        rise = p[k] - p[0]
        measured = np.degrees(np.arctan(abs(rise) / (k * HS)))
        assert abs(measured - deg) <= np.degrees(VS / (k * HS)) + 1e-6
        assert np.all(np.diff(p[: k + 1]) * np.sign(rise + 1e-12) >= -1e-6)  # monotone up to the platform
        if deg > 0:
            up = terrain.tile_params[r][c]["direction"] == "up"
            assert (p[n // 2] < 0) == up


@pytest.mark.parametrize("r", range(3))
def test_rough_amplitude(terrain, r):
    d = LEVELS[r]
    (c,) = _cols(terrain, "rough")
    h = terrain.tile_heights(r, c)
    amp = _table("rough", "amplitude", d)
    assert np.abs(h).max() <= amp + VS / 2 + 1e-9
    assert np.abs(h).max() >= 0.5 * amp


def test_mesh_matches_heightfield_raycast(terrain):
    """Downward rays on a wp.Mesh of triangle_mesh() hit the surface that height_at reports (1 mm)."""
    wp = pytest.importorskip("warp")

    @wp.kernel
    def cast_down(mesh: wp.uint64, xy: wp.array(dtype=wp.vec2), z0: float, out: wp.array(dtype=float)):
        tid = wp.tid()
        o = wp.vec3(xy[tid][0], xy[tid][1], z0)
        q = wp.mesh_query_ray(mesh, o, wp.vec3(0.0, 0.0, -1.0), 1.0e6)
        if q.result:
            out[tid] = z0 - q.t
        else:
            out[tid] = -1.0e9

    vertices, triangles = terrain.triangle_mesh()
    # Watertight: every edge shared by exactly two triangles.
    e = np.sort(np.concatenate([triangles[:, [0, 1]], triangles[:, [1, 2]], triangles[:, [2, 0]]]), axis=1)
    _, counts = np.unique(e, axis=0, return_counts=True)
    assert np.all(counts == 2)
    rng = np.random.default_rng(0)
    lx, ly = terrain.size
    m = 20000
    xy = np.stack([terrain.origin[0] + rng.uniform(0, lx, m), terrain.origin[1] + rng.uniform(0, ly, m)], 1)
    # Also points right next to risers / walls (a fraction of a cell from a sample line).
    xy[:2000, 0] = np.round(xy[:2000, 0] / HS) * HS + rng.uniform(-0.002, 0.002, 2000)
    xy[:, 0] = np.clip(xy[:, 0], terrain.origin[0] + 1e-4, terrain.origin[0] + lx - 1e-4)
    z0 = float(terrain.heights.max()) + 1.0
    with wp.ScopedDevice("cpu"):
        mesh = wp.Mesh(points=wp.array(vertices, dtype=wp.vec3), indices=wp.array(triangles.ravel(), dtype=int))
        xy_wp = wp.array(xy.astype(np.float32), dtype=wp.vec2)
        out = wp.zeros(m, dtype=float)
        wp.launch(cast_down, dim=m, inputs=[mesh.id, xy_wp, z0, out])
        hit = out.numpy()
    expected = terrain.height_at(xy[:, 0].astype(np.float32), xy[:, 1].astype(np.float32))
    assert np.all(hit > -1e8)
    # Steep one-cell ramps (1 m over 5 cm) amplify float32 xy rounding; 1 mm still holds everywhere.
    np.testing.assert_allclose(hit, expected, atol=1e-3)


def test_same_seed_identical_different_seed_differs(flat_cfg):
    cfg = TerrainCfg(num_rows=2, num_cols=6, tile_size=TILE, border_size=0.5, seed=11)
    a, b = generate_terrain(cfg), generate_terrain(cfg)
    np.testing.assert_array_equal(a.heights, b.heights)
    np.testing.assert_array_equal(a.obstacle_mask, b.obstacle_mask)
    assert a.tile_params == b.tile_params
    c = generate_terrain(TerrainCfg(num_rows=2, num_cols=6, tile_size=TILE, border_size=0.5, seed=12))
    (col,) = _cols(a, "rough")
    for r in range(2):
        assert not np.array_equal(a.tile_heights(r, col), c.tile_heights(r, col))


def test_obstacles_in_the_path_spawn_clear_and_height():
    """Obstacles lie where the robot walks (ring around the spawn point; gaps / walls: the band along x), never on
    the spawn square; tall ones 0.5-1.0 m above their ground (details: test_terrain_obstacles.py)."""
    cfg = TerrainCfg(num_rows=3, num_cols=6, tile_size=TILE, border_size=0.5, seed=5)
    t = generate_terrain(cfg)
    ref = generate_terrain(
        TerrainCfg(num_rows=3, num_cols=6, tile_size=TILE, border_size=0.5, seed=5, obstacle_types=())
    )
    n = t.tile_cells
    clear = int(round(PARAM_TABLE["spawn"]["clear_size"].easy / 2 / HS))
    inner = PARAM_TABLE["obstacles"]["inner_radius"].easy
    for r, d in enumerate(LEVELS):
        for c in range(6):
            obs = t.tile_params[r][c]["obstacles"]
            assert len(obs) <= round(PARAM_TABLE["obstacles"]["count"].at(d))
            diff = t.tile_heights(r, c) - ref.tile_heights(r, c)
            np.testing.assert_array_equal(diff != 0, t.tile_obstacle_mask(r, c))
            if d == 0:
                assert not obs
            if d == 1:
                assert obs, t.tile_type_names[c]
            if not obs:
                assert np.all(diff == 0)
                continue
            # The spawn square stays untouched; centres at least inner_radius out (along x on gaps / walls).
            assert not diff[n // 2 - clear : n // 2 + clear + 1, n // 2 - clear : n // 2 + clear + 1].any()
            for o in obs:
                dx, dy = o["x"] - TILE / 2, o["y"] - TILE / 2
                if t.tile_type_names[c] in ("gaps", "walls"):
                    assert abs(dx) >= inner - 1e-9
                else:
                    assert np.hypot(dx, dy) >= inner - 1e-9
                if o["tall"]:
                    x = np.arange(n) * HS
                    if o["kind"] == "box":
                        fp = (np.abs(x - o["x"]) <= o["size_x"] / 2)[:, None] & (np.abs(x - o["y"]) <= o["size_y"] / 2)
                    else:
                        fp = (x[:, None] - o["x"]) ** 2 + (x[None, :] - o["y"]) ** 2 <= (o["size_x"] / 2) ** 2
                    ground = float(ref.tile_heights(r, c)[fp].max())
                    assert 0.5 - VS <= o["top"] - ground <= 1.0 + VS
                    assert np.allclose(t.tile_heights(r, c)[fp], o["top"], atol=1e-6)


def test_bad_input_names_the_field():
    with pytest.raises(ValueError, match=r"'foo'.*stairs.*platforms.*rough.*slope.*gaps.*walls"):
        TerrainCfg(types=("stairs", "foo"))
    with pytest.raises(ValueError, match="'nope'"):
        check_type_name("nope")
    with pytest.raises(ValueError, match="obstacle_types"):
        TerrainCfg(obstacle_types=("bumps",))
    for kwargs, field in [
        (dict(num_rows=0), "num_rows"),
        (dict(num_rows=-2), "num_rows"),
        (dict(num_cols=0), "num_cols"),
        (dict(horizontal_scale=0.0), "horizontal_scale"),
        (dict(horizontal_scale=-0.05), "horizontal_scale"),
        (dict(vertical_scale=0.0), "vertical_scale"),
        (dict(tile_size=0.0), "tile_size"),
        (dict(tile_size=4.03), "tile_size"),
        (dict(border_size=-1.0), "border_size"),
        (dict(type_proportions=(1.0, 2.0)), "type_proportions"),
        (dict(params={"stairs": {"riser": (0.1, 0.2)}}), "riser"),
    ]:
        with pytest.raises(ValueError, match=field):
            TerrainCfg(**kwargs)


def test_param_overrides_and_column_shares():
    cfg = TerrainCfg(
        num_rows=2,
        num_cols=4,
        tile_size=TILE,
        types=("stairs", "gaps"),
        type_proportions=(3, 1),
        params={"stairs": {"step_height": (0.10, 0.10)}},
        obstacle_types=(),
    )
    t = generate_terrain(cfg)
    assert t.tile_type_names == ["stairs", "stairs", "stairs", "gaps"]
    assert all(t.tile_params[r][0]["step_height"] == pytest.approx(0.10) for r in range(2))

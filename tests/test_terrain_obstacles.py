"""Obstacle overlay: none at d = 0, up to 5 in the robot's path at the top level (a ring around the spawn point,
the band along x on gaps / walls), tall and low kinds with their heights, spawn square clear, no overlap and the
min gap, ``Terrain.obstacle_mask`` where the heights were raised, deterministic by seed."""

import math

import numpy as np
import pytest

from terrains import PARAM_TABLE, TERRAIN_TYPES, Terrain, TerrainCfg, generate_terrain
from terrains.config import DIRECTIONAL_TYPES
from terrains.tiles import edge_rise, footprint_clear_distance

HS, VS, TILE = 0.05, 0.005, 8.0
ROWS = 5  # d = 0, 0.25, 0.5, 0.75, 1
PATH = 3.5  # m, straight walk from the spawn point
HALF_WIDTH = 0.15  # m, half the width of the path a walking Lite3 body sweeps (its base is ~0.3 m wide)


def _cfg(seed, rows=ROWS, **kw):
    return TerrainCfg(
        num_rows=rows,
        num_cols=2 * len(TERRAIN_TYPES),
        tile_size=TILE,
        horizontal_scale=HS,
        vertical_scale=VS,
        border_size=0.5,
        seed=seed,
        **kw,
    )


@pytest.fixture(scope="module")
def pair():
    """The terrain and the same terrain without obstacles (same tiles: obstacles draw after the tile)."""
    return generate_terrain(_cfg(7)), generate_terrain(_cfg(7, obstacle_types=()))


@pytest.fixture(scope="module")
def tops():
    """Top-level tiles of a few seeds: ``[(terrain, col)]`` for every column of row 1 (d = 1)."""
    out = []
    for seed in range(4):
        t = generate_terrain(_cfg(100 + seed, rows=2))
        out += [(t, c) for c in range(t.num_cols)]
    return out


def _p(name, d):
    return PARAM_TABLE["obstacles"][name].at(d)


def _footprint(o, n):
    x = np.arange(n) * HS
    if o["kind"] == "box":
        return (np.abs(x - o["x"]) <= o["size_x"] / 2)[:, None] & (np.abs(x - o["y"]) <= o["size_y"] / 2)[None, :]
    assert o["size_x"] == o["size_y"]
    return (x[:, None] - o["x"]) ** 2 + (x[None, :] - o["y"]) ** 2 <= (o["size_x"] / 2) ** 2


def _tiles(t):
    for r in range(t.num_rows):
        for c in range(t.num_cols):
            yield r, c, float(t.tile_difficulty[r]), t.tile_type_names[c], t.tile_params[r][c]["obstacles"]


def test_none_at_zero_difficulty_count_grows_to_the_table(pair):
    t, ref = pair
    means = []
    for r in range(ROWS):
        counts = []
        for c in range(t.num_cols):
            obs = t.tile_params[r][c]["obstacles"]
            assert len(obs) <= round(_p("count", float(t.tile_difficulty[r])))
            counts.append(len(obs))
        means.append(np.mean(counts))
    assert means[0] == 0
    i0, i1, _, _ = t.tile_index_range(0, 0)
    assert not t.obstacle_mask[:i1].any()
    np.testing.assert_array_equal(t.heights[:i1], ref.heights[:i1])
    assert all(b >= a for a, b in zip(means, means[1:])) and means[-1] >= 4.5, means


def test_every_type_has_obstacles_at_the_top_level(tops):
    by_type = {}
    for t, c in tops:
        by_type.setdefault(t.tile_type_names[c], []).append(len(t.tile_params[1][c]["obstacles"]))
    assert sorted(by_type) == sorted(TERRAIN_TYPES)
    for name, counts in by_type.items():
        assert min(counts) >= (3 if name in DIRECTIONAL_TYPES else 5), (name, counts)


def test_directional_obstacles_lie_on_the_walk_along_x(tops):
    """Gaps / walls: every top-level tile has an obstacle on the centre line within 3.5 m ahead (+x) and
    behind (-x); all centres lie in the band (|x| within the radii; gaps: within lane_width / 2; walls: the
    footprint on the corridor floor)."""
    inner, outer, lane = _p("inner_radius", 1.0), _p("outer_radius", 1.0), _p("lane_width", 1.0) / 2
    k = int(round(PATH / HS))
    checked = 0
    for t, c in tops:
        name = t.tile_type_names[c]
        if name not in DIRECTIONAL_TYPES:
            continue
        n, m = t.tile_cells, t.tile_obstacle_mask(1, c)
        assert m[n // 2 : n // 2 + k + 1, n // 2].any(), f"{name}: nothing ahead on the centre line"
        assert m[n // 2 - k : n // 2, n // 2].any(), f"{name}: nothing behind on the centre line"
        p = t.tile_params[1][c]
        for o in p["obstacles"]:
            dx, dy = o["x"] - TILE / 2, o["y"] - TILE / 2
            assert inner - 1e-9 <= abs(dx) <= outer + 1e-9
            if name == "gaps":
                assert abs(dy) <= lane + 1e-9
                assert np.all(t.tile_heights(1, c)[_footprint(o, n)] >= 0), "gaps obstacles stand on land"
            else:
                hw = int(round(p["corridor_width"] / 2 / HS))
                cols = np.flatnonzero(_footprint(o, n).any(axis=0))
                assert cols[0] >= n // 2 - hw and cols[-1] <= n // 2 + hw - 1, "inside the corridor"
        checked += 1
    assert checked == 2 * 2 * 4


def test_non_directional_obstacles_ring_the_spawn_and_block_random_headings(tops):
    """Stairs, platforms, rough, slope: centres in the ring [inner_radius, outer_radius] around the spawn point;
    over many tiles more than 20 % of 3.5 m straight walks (a 0.3 m wide path) at a random heading meet one."""
    inner, outer = _p("inner_radius", 1.0), _p("outer_radius", 1.0)
    rng = np.random.default_rng(0)
    hits = walks = 0
    for t, c in tops:
        if t.tile_type_names[c] in DIRECTIONAL_TYPES:
            continue
        n = t.tile_cells
        for o in t.tile_params[1][c]["obstacles"]:
            assert inner - 1e-9 <= math.hypot(o["x"] - TILE / 2, o["y"] - TILE / 2) <= outer + 1e-9
        a, b = np.nonzero(t.tile_obstacle_mask(1, c))
        px, py = (a - n / 2) * HS, (b - n / 2) * HS  # obstacle samples relative to the spawn point
        for heading in rng.uniform(-math.pi, math.pi, 100):
            ux, uy = math.cos(heading), math.sin(heading)
            along, across = px * ux + py * uy, np.abs(py * ux - px * uy)
            hits += bool(np.any((along >= 0) & (along <= PATH) & (across <= HALF_WIDTH)))
            walks += 1
    assert walks == 4 * 8 * 100
    assert hits / walks > 0.2, hits / walks


def test_spawn_square_stays_clear(pair):
    t, ref = pair
    n = t.tile_cells
    half = int(math.ceil((PARAM_TABLE["spawn"]["clear_size"].easy / 2 + _p("margin", 1.0)) / HS)) - 1
    for r, c, _d, name, _obs in _tiles(t):
        sq = (slice(n // 2 - half, n // 2 + half + 1),) * 2
        assert not t.tile_obstacle_mask(r, c)[sq].any(), (r, name)
        np.testing.assert_array_equal(t.tile_heights(r, c)[sq], ref.tile_heights(r, c)[sq])


def test_tall_and_low_kinds_and_their_heights(pair):
    t, ref = pair
    n = t.tile_cells
    kinds = {name: set() for name in TERRAIN_TYPES}
    shapes = set()
    for r, c, d, name, obs in _tiles(t):
        h, g = t.tile_heights(r, c).astype(np.float64), ref.tile_heights(r, c).astype(np.float64)
        for o in obs:
            fp = _footprint(o, n)
            assert fp.any()
            assert _p("size_min", d) - 1e-9 <= min(o["size_x"], o["size_y"])
            assert max(o["size_x"], o["size_y"]) <= _p("size_max", d) + 1e-9
            assert o["top"] == pytest.approx(h[fp].max(), abs=1e-6)
            if o["tall"]:  # flat top, too tall to climb
                ground = g[fp].max()
                assert np.allclose(h[fp], o["top"], atol=1e-6)
                assert o["height"] == pytest.approx(o["top"] - ground, abs=1e-6)
                assert _p("tall_height_min", d) - VS <= o["height"] <= _p("tall_height_max", d) + VS
            else:  # a slab on the ground: every footprint sample raised by its thickness, a low step at its edge
                np.testing.assert_allclose(h[fp] - g[fp], o["height"], atol=1e-6)
                assert _p("low_height_min", d) - VS / 2 <= o["height"] <= _p("low_height_max", d) + VS / 2
                assert o["top"] - g[fp].max() <= _p("low_height_max", d) + VS / 2
                assert edge_rise(h, g, fp) <= _p("low_edge_step", d) + 1e-6
            kinds[name].add(o["tall"])
            shapes.add(o["kind"])
    assert shapes == {"box", "cylinder"}
    for name in TERRAIN_TYPES:
        assert kinds[name] == {True, False}, name


def test_walls_tall_obstacles_leave_a_passage(pair):
    """A tall obstacle in the corridor leaves passage_width free on one side; where the corridor cannot (the
    top level: 0.6 m wide) all its obstacles are low."""
    t, _ = pair
    n = t.tile_cells
    talls = 0
    for r, c, d, name, obs in _tiles(t):
        if name != "walls":
            continue
        hw = int(round(t.tile_params[r][c]["corridor_width"] / 2 / HS))
        lo, hi = n // 2 - hw, n // 2 + hw - 1
        for o in obs:
            if o["tall"]:
                cols = np.flatnonzero(_footprint(o, n).any(axis=0))
                assert max(cols[0] - lo, hi - cols[-1]) * HS >= _p("passage_width", d) - 1e-9
                talls += 1
        if d == 1.0:
            assert obs and not any(o["tall"] for o in obs)
    assert talls > 0


def test_obstacle_mask_is_where_heights_were_raised(pair):
    t, ref = pair
    assert t.obstacle_mask.dtype == np.bool_ and t.obstacle_mask.shape == t.heights.shape
    np.testing.assert_array_equal(t.obstacle_mask, t.heights != ref.heights)
    assert np.all(t.heights[t.obstacle_mask] > ref.heights[t.obstacle_mask])
    n = t.tile_cells
    for r, c, _d, _name, obs in _tiles(t):
        union = np.zeros((n, n), dtype=bool)
        for o in obs:
            union |= _footprint(o, n)
            x0, y0, _ = t.tile_origins[r, c]  # the tile centre in world coordinates
            assert o["world_x"] == pytest.approx(x0 + o["x"] - TILE / 2, abs=1e-5)
            assert o["world_y"] == pytest.approx(y0 + o["y"] - TILE / 2, abs=1e-5)
        np.testing.assert_array_equal(t.tile_obstacle_mask(r, c), union)
    assert ref.obstacle_mask.shape == ref.heights.shape and not ref.obstacle_mask.any()


def test_no_overlap_and_min_gap(pair):
    t, _ = pair
    n = t.tile_cells
    pairs = 0
    for r, _c, d, name, obs in _tiles(t):
        pts = [np.argwhere(_footprint(o, n)) * HS for o in obs]
        for i in range(len(obs)):
            for j in range(i + 1, len(obs)):
                gap = np.sqrt(((pts[i][:, None, :] - pts[j][None, :, :]) ** 2).sum(-1)).min()
                assert gap >= _p("min_gap", d) - 1e-9, (r, name, i, j, gap)
                assert footprint_clear_distance(obs[i], obs[j]) >= _p("min_gap", d) - 1e-9
                pairs += 1
    assert pairs > 50


def test_deterministic_by_seed(pair):
    t, _ = pair
    again = generate_terrain(_cfg(7))
    np.testing.assert_array_equal(again.obstacle_mask, t.obstacle_mask)
    assert again.tile_params == t.tile_params
    other = generate_terrain(_cfg(8))
    assert not np.array_equal(other.obstacle_mask, t.obstacle_mask)


def test_footprint_clear_distance():
    box = dict(kind="box", x=0.0, y=0.0, size_x=0.4, size_y=0.2)
    assert footprint_clear_distance(box, dict(box, x=1.0)) == pytest.approx(0.6)
    assert footprint_clear_distance(box, dict(box, x=1.0, y=1.0)) == pytest.approx(math.hypot(0.6, 0.8))
    cyl = dict(kind="cylinder", x=0.0, y=1.0, size_x=0.4, size_y=0.4)
    assert footprint_clear_distance(cyl, dict(cyl, x=1.0)) == pytest.approx(0.6)
    assert footprint_clear_distance(box, cyl) == pytest.approx(0.7)
    assert footprint_clear_distance(cyl, dict(box, x=0.5, y=1.0)) == pytest.approx(0.1)
    assert footprint_clear_distance(box, dict(box, x=0.1)) == 0.0


def test_terrain_without_mask_defaults_to_none_marked(pair):
    t, _ = pair
    fields = {
        k: getattr(t, k)
        for k in (
            "heights",
            "horizontal_scale",
            "vertical_scale",
            "origin",
            "tile_size",
            "num_rows",
            "num_cols",
            "border_cells",
            "tile_origins",
            "tile_type_names",
            "tile_type_ids",
            "tile_difficulty",
            "tile_params",
            "cfg",
        )
    }
    bare = Terrain(**fields)
    assert bare.obstacle_mask.shape == t.heights.shape and not bare.obstacle_mask.any()
    with pytest.raises(ValueError, match="obstacle_mask"):
        Terrain(**fields, obstacle_mask=np.zeros((3, 3), dtype=bool))

"""TerrainCurriculum: assignment, the legged_gym level rule with scripted outcomes, wrap at the top, state."""

import numpy as np
import pytest
import torch

from terrains import TerrainCfg, TerrainCurriculum, generate_terrain

ROWS, COLS, TILE = 4, 6, 4.0


@pytest.fixture(scope="module")
def terrain():
    return generate_terrain(
        TerrainCfg(num_rows=ROWS, num_cols=COLS, tile_size=TILE, border_size=0.5, obstacle_types=(), seed=1)
    )


def test_assignment(terrain):
    cur = TerrainCurriculum(terrain, num_envs=60, device="cpu", seed=0, max_init_level=2)
    assert cur.levels.dtype == torch.long and cur.cols.dtype == torch.long
    assert cur.levels.shape == cur.cols.shape == (60,)
    assert int(cur.levels.min()) >= 0 and int(cur.levels.max()) <= 2
    assert torch.equal(torch.bincount(cur.cols, minlength=COLS), torch.full((COLS,), 10))
    assert sorted(set(cur.levels.tolist())) == [0, 1, 2]  # random init spread over [0, max_init_level]
    ids = torch.tensor([0, 17, 59])
    pos = cur.spawn_positions(ids)
    assert pos.shape == (3, 3)
    expect = terrain.tile_origins[cur.levels[ids].numpy(), cur.cols[ids].numpy()]
    np.testing.assert_allclose(pos.numpy(), expect)
    with pytest.raises(ValueError, match="num_envs"):
        TerrainCurriculum(terrain, num_envs=0)


def test_level_rule_up_down_stay_clip(terrain):
    cur = TerrainCurriculum(terrain, num_envs=6, device="cpu", seed=0)
    cur.levels[:] = torch.tensor([1, 1, 1, 0, 2, 1])
    ids = torch.arange(6)
    half = TILE / 2
    # env0: walked farther than half a tile -> up (even though it fell short of the command).
    # env1: less than half the commanded distance -> down. env2: in between -> stays.
    # env3: down at level 0 -> clipped at 0. env4: exactly half a tile is not "farther" -> stays.
    # env5: less than half the commanded distance but farther than half a tile -> up.
    distance = torch.tensor([half + 0.1, 0.5, 1.5, 0.1, half, half + 0.5])
    commanded = torch.tensor([20.0, 2.0, 2.0, 4.0, 3.0, 10.0])
    cur.update(ids, distance, commanded)
    assert cur.levels.tolist() == [2, 0, 1, 0, 2, 2]
    # Only the listed envs change.
    cur.update(torch.tensor([1]), torch.tensor([half + 1.0]), torch.tensor([1.0]))
    assert cur.levels.tolist() == [2, 1, 1, 0, 2, 2]


def test_update_masked_matches_update(terrain):
    a = TerrainCurriculum(terrain, num_envs=6, device="cpu", seed=0)
    b = TerrainCurriculum(terrain, num_envs=6, device="cpu", seed=0)
    for cur in (a, b):
        cur.levels[:] = torch.tensor([1, 1, 1, 0, 2, ROWS - 1])
    distance = torch.tensor([TILE, 0.5, TILE, 0.1, 1.5, TILE])
    commanded = torch.tensor([1.0, 2.0, 1.0, 4.0, 2.0, 1.0])
    mask = torch.tensor([True, True, False, True, True, False])
    a.update(torch.tensor([0, 1, 3, 4]), distance[mask], commanded[mask])
    b.update_masked(mask, distance, commanded)
    assert torch.equal(a.levels, b.levels)
    assert b.levels.tolist() == [2, 0, 1, 0, 2, ROWS - 1]  # masked-out envs keep their level


def test_top_level_wraps_to_random(terrain):
    cur = TerrainCurriculum(terrain, num_envs=200, device="cpu", seed=3)
    cur.levels[:] = ROWS - 1
    ids = torch.arange(200)
    cur.update(ids, torch.full((200,), TILE), torch.full((200,), 1.0))
    lv = cur.levels
    assert int(lv.min()) >= 0 and int(lv.max()) <= ROWS - 1
    assert len(set(lv.tolist())) == ROWS  # spread over all levels, not pinned at the top
    # Not moving up at the top keeps the level.
    cur.levels[:] = ROWS - 1
    cur.update(ids, torch.full((200,), 1.0), torch.full((200,), 1.0))
    assert torch.all(cur.levels == ROWS - 1)


def test_mean_level_per_type(terrain):
    cur = TerrainCurriculum(terrain, num_envs=12, device="cpu", seed=0)
    cur.levels[:] = torch.arange(12) % ROWS
    means = cur.mean_level_per_type()
    assert set(means) == set(terrain.tile_type_names)
    for t, v in means.items():
        assert isinstance(v, torch.Tensor) and v.ndim == 0
        mask = np.array([terrain.tile_type_names[c] == t for c in cur.cols.tolist()])
        assert float(v) == pytest.approx(cur.levels.numpy()[mask].mean())


def test_env_type_name_is_its_columns_type():
    # 8 columns: stairs and slope get two each, so the per-column list differs from TERRAIN_TYPES' order.
    terrain = generate_terrain(
        TerrainCfg(num_rows=2, num_cols=8, tile_size=TILE, border_size=0.5, obstacle_types=(), seed=1)
    )
    cur = TerrainCurriculum(terrain, num_envs=16, device="cpu", seed=0)
    names = [cur.env_type_name(e) for e in range(16)]
    assert names == [terrain.tile_type_names[c] for c in cur.cols.tolist()]
    per_column_at_type_index = [cur.type_names[int(i)] for i in cur.env_type_ids]
    assert names != per_column_at_type_index, "the test terrain must tell the two lookups apart"


def test_state_dict_round_trip(terrain):
    a = TerrainCurriculum(terrain, num_envs=32, device="cpu", seed=5)
    ids = torch.arange(32)
    a.update(ids, torch.rand(32, generator=torch.Generator().manual_seed(0)) * TILE, torch.full((32,), 3.0))
    state = a.state_dict()
    b = TerrainCurriculum(terrain, num_envs=32, device="cpu", seed=99)
    b.load_state_dict(state)
    assert torch.equal(a.levels, b.levels) and torch.equal(a.cols, b.cols)
    # The generator state travels too: the same top-level wraps draw the same random levels.
    for cur in (a, b):
        cur.levels[:] = ROWS - 1
        cur.update(ids, torch.full((32,), TILE), torch.full((32,), 1.0))
    assert torch.equal(a.levels, b.levels)
    # torch.load(map_location=...) may hand the state back on another device or as another dtype (a CUDA resume
    # got a cuda ByteTensor, which Generator.set_state refuses): it is converted, the stream continues.
    c = TerrainCurriculum(terrain, num_envs=32, device="cpu", seed=99)
    c.load_state_dict(dict(a.state_dict(), generator_state=a.state_dict()["generator_state"].long()))
    for cur in (a, c):
        cur.levels[:] = ROWS - 1
        cur.update(ids, torch.full((32,), TILE), torch.full((32,), 1.0))
    assert torch.equal(a.levels, c.levels)
    with pytest.raises(ValueError, match="disagree"):
        TerrainCurriculum(terrain, num_envs=8).load_state_dict(dict(state, cols=state["cols"][:5]))
    bad = dict(state, levels=torch.full((32,), ROWS))
    with pytest.raises(ValueError, match="levels"):
        b.load_state_dict(bad)


def test_state_of_another_env_count_keeps_the_level_distribution_per_column(terrain):
    """A 4096-env checkpoint resumed with fewer (or more) envs: own columns, levels drawn per column."""
    a = TerrainCurriculum(terrain, num_envs=300, device="cpu", seed=1)
    a.levels.copy_(a.cols % ROWS)  # column c sits at level c mod ROWS
    for n in (7, 1000):
        b = TerrainCurriculum(terrain, num_envs=n, device="cpu", seed=2)
        cols = b.cols.clone()
        with pytest.warns(UserWarning, match="state of 300 envs loaded into"):
            b.load_state_dict(a.state_dict())
        assert torch.equal(b.cols, cols), "the column assignment stays this curriculum's own"
        assert torch.equal(b.levels, b.cols % ROWS), "each env's level comes from the saved envs of its column"
    with pytest.warns(UserWarning, match="generator state is of another device type"):
        b.load_state_dict(dict(a.state_dict(), generator_state=torch.zeros(16, dtype=torch.uint8)))

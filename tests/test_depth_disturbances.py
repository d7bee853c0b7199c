"""Disturbances: identity at strength 0, full block, noise statistics, dropout rate, occlusions, tall grass, shake."""

import math

import pytest
import torch

from sim.raycast_depth import (
    DepthDisturbanceCfg,
    DropoutCfg,
    FullBlockCfg,
    LatencyCfg,
    NoiseCfg,
    OcclusionCfg,
    ShakeCfg,
    TallGrassCfg,
    apply_disturbances,
    sample_latency,
    sample_shake_quat,
)


def base_depth(n=16, h=48, w=64, seed=0):
    g = torch.Generator().manual_seed(seed)
    return 0.3 + 1.5 * torch.rand(n, h, w, generator=g)


def gen(seed=1):
    return torch.Generator().manual_seed(seed)


def test_strength_zero_is_identity():
    cfg = DepthDisturbanceCfg(
        noise=NoiseCfg(prob=1.0, std=0.0),
        shake=ShakeCfg(prob=1.0, max_deg=0.0),
        occlusion=OcclusionCfg(prob=1.0, num_patches=0),
        dropout=DropoutCfg(prob=1.0, rate=0.0),
        full_block=FullBlockCfg(prob=0.0),
        latency=LatencyCfg(prob=1.0, max_extra_steps=0),
        tall_grass=TallGrassCfg(prob=1.0, num_blades=0),
    )
    for c in (cfg, DepthDisturbanceCfg.none()):
        d = base_depth()
        ref = d.clone()
        apply_disturbances(d, c, gen())
        assert torch.equal(d, ref)
        q = sample_shake_quat(c.shake, torch.empty(5, 4), gen())
        assert torch.equal(q, torch.tensor([[0.0, 0.0, 0.0, 1.0]] * 5))
        lat = sample_latency(c.latency, 2, torch.arange(5), torch.zeros(5, dtype=torch.long), gen())
        assert torch.equal(lat, torch.full((5,), 2))


@pytest.mark.parametrize("value, expected", [("near", 0.1), ("far", 2.0)])
def test_full_block_occludes_everything(value, expected):
    d = base_depth()
    apply_disturbances(d, DepthDisturbanceCfg(full_block=FullBlockCfg(prob=1.0, value=value)), gen(), 0.1, 2.0)
    assert torch.all(d == expected)


def test_noise_std_matches_config():
    d = torch.ones(64, 48, 64)
    apply_disturbances(d, DepthDisturbanceCfg(noise=NoiseCfg(prob=1.0, std=0.02)), gen())
    r = d - 1.0
    assert abs(r.std().item() - 0.02) < 0.02 * 0.01  # 196k samples: std error ~0.16 %
    assert abs(r.mean().item()) < 1e-4
    # per-env probability: about half of the envs are noisy, the rest untouched
    d = torch.ones(2000, 4, 4)
    apply_disturbances(d, DepthDisturbanceCfg(noise=NoiseCfg(prob=0.5, std=0.02)), gen())
    noisy = (d != 1.0).any(dim=(1, 2)).float().mean().item()
    assert abs(noisy - 0.5) < 0.05


def test_dropout_rate_sets_pixels_to_far():
    d = torch.ones(32, 48, 64)
    apply_disturbances(d, DepthDisturbanceCfg(dropout=DropoutCfg(prob=1.0, rate=0.1)), gen(), far=2.0)
    frac = (d == 2.0).float().mean().item()
    assert abs(frac - 0.1) < 0.005
    assert torch.all((d == 1.0) | (d == 2.0))


def test_occlusion_patches_are_rectangles_of_fill():
    d = torch.ones(50, 48, 64)
    cfg = DepthDisturbanceCfg(occlusion=OcclusionCfg(prob=1.0, num_patches=1, max_size=0.3, fill="zero"))
    apply_disturbances(d, cfg, gen())
    occ = d == 0.0
    assert torch.all(occ.any(dim=(1, 2)))  # every env has a patch
    for e in range(50):
        rows = occ[e].any(dim=1).nonzero().flatten()
        cols = occ[e].any(dim=0).nonzero().flatten()
        box = occ[e, rows.min() : rows.max() + 1, cols.min() : cols.max() + 1]
        assert torch.all(box)  # the occluded set is exactly one filled rectangle
        assert occ[e].sum() == box.numel()
        assert box.shape[0] <= 1 + 0.3 * 48 and box.shape[1] <= 1 + 0.3 * 64


def test_tall_grass_is_short_vertical_structure():
    d = torch.full((20, 48, 64), 1.5)
    cfg = DepthDisturbanceCfg(tall_grass=TallGrassCfg(prob=1.0, num_blades=5, max_width_px=2, depth_range=(0.1, 0.4)))
    apply_disturbances(d, cfg, gen())
    grass = d < 1.5
    assert torch.all(grass.any(dim=(1, 2)))
    assert torch.all((d[grass] >= 0.1) & (d[grass] <= 0.4))
    # columns: occluded from some row down to the image bottom (blades rise from below), <= 5 * 2 columns
    for e in range(20):
        cols = grass[e].any(dim=0)
        assert 1 <= cols.sum() <= 10
        for c in cols.nonzero().flatten():
            col = grass[e, :, c]
            top = col.nonzero().min()
            assert torch.all(col[top:]) and col[-1]
            assert torch.all(d[e, top:, c] == d[e, -1, c])  # one depth per column (a blade)


def test_shake_quat_is_small_unit_rotation():
    q = sample_shake_quat(ShakeCfg(prob=1.0, max_deg=2.0), torch.empty(1000, 4), gen())
    torch.testing.assert_close(q.norm(dim=1), torch.ones(1000), atol=1e-6, rtol=0)
    angle = 2.0 * torch.acos(q[:, 3].clamp(max=1.0))
    assert angle.max() <= math.radians(2.0) * math.sqrt(3) + 1e-6
    assert angle.mean() > math.radians(0.5)
    lat = sample_latency(
        LatencyCfg(prob=1.0, max_extra_steps=3), 1, torch.arange(500), torch.zeros(500, dtype=torch.long), gen()
    )
    assert lat.min() == 1 and lat.max() == 4


def test_presets_and_validation():
    tr, ev = DepthDisturbanceCfg.train(), DepthDisturbanceCfg.eval()
    assert tr.shake.max_deg == 2.0 and ev.shake.max_deg > tr.shake.max_deg
    assert ev.noise.std > tr.noise.std and ev.tall_grass.num_blades > tr.tall_grass.num_blades
    d = base_depth()
    apply_disturbances(d, ev, gen())  # runs with everything on
    assert torch.isfinite(d).all()
    with pytest.raises(ValueError, match="NoiseCfg.std"):
        NoiseCfg(prob=1.0, std=-1.0)
    with pytest.raises(ValueError, match="ShakeCfg.prob"):
        ShakeCfg(prob=1.5)
    with pytest.raises(ValueError, match="FullBlockCfg.value"):
        FullBlockCfg(value="black")
    with pytest.raises(ValueError, match="OcclusionCfg.num_patches"):
        OcclusionCfg(num_patches=1.5)
    with pytest.raises(ValueError, match="DepthDisturbanceCfg.noise"):
        DepthDisturbanceCfg(noise=0.1)
    with pytest.raises(ValueError, match="depth"):
        apply_disturbances(torch.ones(4, 4), tr)


def test_draws_follow_the_generator_and_per_env_probabilities():
    cfg = DepthDisturbanceCfg.train()
    a, b, c = base_depth(), base_depth(), base_depth()
    apply_disturbances(a, cfg, gen(5))
    apply_disturbances(b, cfg, gen(5))
    apply_disturbances(c, cfg, gen(6))
    assert torch.equal(a, b), "same generator state, same disturbances"
    assert not torch.equal(a, c)
    # per-env flags: occlusion at prob 0.3 over 4000 envs (a patch of fill 0 marks an occluded env)
    d = torch.ones(4000, 8, 8)
    apply_disturbances(d, DepthDisturbanceCfg(occlusion=OcclusionCfg(prob=0.3, num_patches=1, max_size=0.5)), gen())
    assert abs((d == 0.0).any(dim=(1, 2)).float().mean().item() - 0.3) < 0.03
    # successive calls on one generator draw anew
    g = gen()
    e1, e2 = torch.ones(64, 8, 8), torch.ones(64, 8, 8)
    apply_disturbances(e1, DepthDisturbanceCfg(noise=NoiseCfg(prob=1.0, std=0.1)), g)
    apply_disturbances(e2, DepthDisturbanceCfg(noise=NoiseCfg(prob=1.0, std=0.1)), g)
    assert not torch.equal(e1, e2)


def test_order_noise_after_patches_and_block_last():
    # A zero-fill patch then noise: the patch is noisy (noise comes after occlusion); dropout sets far, block wins.
    d = torch.ones(200, 16, 16)
    cfg = DepthDisturbanceCfg(
        occlusion=OcclusionCfg(prob=1.0, num_patches=1, max_size=0.5), noise=NoiseCfg(prob=1.0, std=0.01)
    )
    apply_disturbances(d, cfg, gen())
    assert (d.abs() < 0.05).any() and not (d == 0.0).any()
    d = torch.ones(10, 16, 16)
    apply_disturbances(
        d,
        DepthDisturbanceCfg(dropout=DropoutCfg(prob=1.0, rate=0.5), full_block=FullBlockCfg(prob=1.0, value="near")),
        gen(),
        0.1,
        2.0,
    )
    assert torch.all(d == 0.1)


def test_bad_depth_input_is_named():
    with pytest.raises(ValueError, match="contiguous float32"):
        apply_disturbances(torch.ones(4, 8, 8, dtype=torch.float64), DepthDisturbanceCfg.train(), gen())
    with pytest.raises(ValueError, match="not contiguous"):
        apply_disturbances(torch.ones(4, 8, 8).transpose(1, 2), DepthDisturbanceCfg.train(), gen())
    with pytest.raises(ValueError, match=r"\(N, H, W\)"):
        apply_disturbances(torch.ones(8, 8), DepthDisturbanceCfg.train(), gen())

"""The episode-end kernel (sim/newton_env/episode_end.py) against the torch formulas it replaced."""

from __future__ import annotations

import pytest
import torch
import warp as wp

from sim.newton_env.episode_end import COUNT_NAMES, EpisodeEnd

N, B, BASE, THIGHS, ITER_BITS = 256, 13, 0, (2, 5, 8, 11), 0b0110


def make(thighs=THIGHS, terminate_on_base=True, seed=0):
    wp.init()
    g = torch.Generator().manual_seed(seed)
    force = torch.randn(N, B, 3, generator=g) * (torch.rand(N, B, 1, generator=g) < 0.1)
    bufs = dict(
        healthy=torch.rand(N, generator=g) > 0.05,
        force=force,
        rpy=(torch.rand(N, 3, generator=g) - 0.5) * 2.6,
        episode_length=torch.randint(0, 12, (N,), generator=g),
        overflow=torch.randint(0, 16, (N,), generator=g, dtype=torch.int32) * (torch.rand(N, generator=g) < 0.2),
        in_contact=torch.zeros(N, B, dtype=torch.bool),
        terminated=torch.zeros(N, dtype=torch.bool),
        time_out=torch.zeros(N, dtype=torch.bool),
        reset=torch.zeros(N, dtype=torch.bool),
    )
    end = EpisodeEnd(
        healthy=bufs["healthy"],
        contact_force=wp.from_torch(bufs["force"].view(-1, 3), dtype=wp.vec3),
        rpy=bufs["rpy"],
        episode_length=bufs["episode_length"],
        overflow=bufs["overflow"],
        in_contact=bufs["in_contact"],
        terminated=bufs["terminated"],
        time_out=bufs["time_out"],
        reset=bufs["reset"],
        contact_threshold=1.0,
        base_body=BASE,
        terminate_on_base=terminate_on_base,
        thighs=thighs,
        max_roll=1.0,
        max_pitch=0.8,
        max_episode_length=10,
        iteration_bits=ITER_BITS,
    )
    return end, bufs


@pytest.mark.parametrize("thighs,on_base", [(THIGHS, True), ((), False)])
def test_flags_and_counts_match_the_torch_formulas(thighs, on_base):
    end, b = make(thighs, on_base)
    counts = end.update()
    contact = b["force"].norm(dim=-1) > 1.0
    done = ~b["healthy"] | (b["rpy"][:, 0].abs() > 1.0) | (b["rpy"][:, 1].abs() > 0.8)
    if on_base:
        done |= contact[:, BASE]
    if thighs:
        done |= contact[:, list(thighs)].any(dim=1)
    out = b["episode_length"] >= 10
    assert torch.equal(b["in_contact"], contact)
    assert torch.equal(b["terminated"], done) and torch.equal(b["time_out"], out)
    assert torch.equal(b["reset"], done | out)
    o = b["overflow"]
    expected = [
        (~b["healthy"]).sum(),
        contact[:, BASE].sum(),
        out.sum(),
        done.sum(),
        ((o & ~ITER_BITS) != 0).sum(),
        ((o & ITER_BITS) != 0).sum(),
    ]
    assert counts.tolist() == [float(e) for e in expected]
    assert all(e > 0 for e in expected)  # every count is exercised by the random inputs
    assert len(COUNT_NAMES) == counts.numel()


def test_counts_are_a_new_tensor_per_step():
    end, _ = make()
    first = end.update()
    second = end.update()
    assert first.data_ptr() != second.data_ptr() and torch.equal(first, second)


def test_contact_array_of_the_wrong_size_is_refused():
    with pytest.raises(ValueError, match="contact forces for"):
        EpisodeEnd(
            healthy=torch.ones(4, dtype=torch.bool),
            contact_force=wp.zeros(4 * 12, dtype=wp.vec3, device="cpu"),
            rpy=torch.zeros(4, 3),
            episode_length=torch.zeros(4, dtype=torch.long),
            overflow=torch.zeros(4, dtype=torch.int32),
            in_contact=torch.zeros(4, 13, dtype=torch.bool),
            terminated=torch.zeros(4, dtype=torch.bool),
            time_out=torch.zeros(4, dtype=torch.bool),
            reset=torch.zeros(4, dtype=torch.bool),
            contact_threshold=1.0,
            base_body=0,
            terminate_on_base=True,
            thighs=(),
            max_roll=1.0,
            max_pitch=1.0,
            max_episode_length=10,
            iteration_bits=ITER_BITS,
        )

"""The estimator's segment pass encodes each distinct depth frame once and matches encoding every step."""

from __future__ import annotations

import torch

from learning.estimator import Estimator, EstimatorDims
from learning.estimator.estimator import encode_distinct_frames, frame_sources, new_frame_mask
from learning.variants import get_variant

torch.set_num_threads(2)
DIMS = EstimatorDims(
    obs_dim=45, history_len=10, explicit_group_dim=11, depth_shape=(2, 12, 16), height_scan_dim=33, foot_scan_dim=20
)


def _depth_held_for(period: torch.Tensor, T: int) -> torch.Tensor:
    """``(T, B, 2, 12, 16)`` random frames, env b holding each frame for ``period[b]`` steps."""
    B = period.numel()
    fresh = torch.rand(T, B, 2, 12, 16)
    t = torch.arange(T).view(T, 1)
    held = (t // period.view(1, B)) * period.view(1, B)  # step whose frame env b shows at t
    return fresh[held, torch.arange(B).view(1, B)]


def test_sources_point_at_the_last_distinct_step():
    depth = _depth_held_for(torch.tensor([1, 2, 5]), T=6)
    distinct, source = frame_sources(new_frame_mask(depth))
    B = 3
    # env 0: new every step; env 1: t = 0, 2, 4; env 2: t = 0, 5.
    expect_new = sorted([t * B + 0 for t in range(6)] + [t * B + 1 for t in (0, 2, 4)] + [0 * B + 2, 5 * B + 2])
    assert distinct.tolist() == expect_new
    t_src = (source // B).view(6, B)
    assert t_src[:, 0].tolist() == [0, 1, 2, 3, 4, 5]
    assert t_src[:, 1].tolist() == [0, 0, 2, 2, 4, 4]
    assert t_src[:, 2].tolist() == [0, 0, 0, 0, 0, 5]
    assert ((source % B).view(6, B) == torch.arange(B)).all()


def test_distinct_encoding_equals_encoding_every_frame():
    torch.manual_seed(0)
    est = Estimator(get_variant("kivi"), DIMS).train()
    encoder = est.visuospatial.depth_encoder.double()  # float64: summation order does not blur the comparison
    T, B = 24, 6
    depth = _depth_held_for(torch.tensor([5, 5, 1, 3, 24, 5]), T).double()
    seen = []
    hook = encoder.register_forward_hook(lambda m, args, out: seen.append(args[0].shape[0]))
    fast = encode_distinct_frames(encoder, depth)
    hook.remove()
    assert seen == [5 + 5 + 24 + 8 + 1 + 5]  # the CNN ran on the distinct frames only
    (fast * torch.linspace(-1, 1, fast.numel()).view_as(fast)).sum().backward()
    grads_fast = [p.grad.clone() for p in encoder.parameters()]
    encoder.zero_grad()
    full = encoder(depth.reshape(T * B, 2, 12, 16))
    (full * torch.linspace(-1, 1, full.numel()).view_as(full)).sum().backward()
    torch.testing.assert_close(fast, full, rtol=1e-10, atol=1e-12)
    for g_fast, p in zip(grads_fast, encoder.parameters()):
        torch.testing.assert_close(g_fast, p.grad, rtol=1e-9, atol=1e-11)


def test_segment_pass_matches_stepping():
    """forward_sequence over a segment (distinct-frame encoding) equals T single steps of the policy path."""
    torch.manual_seed(1)
    est = Estimator(get_variant("kivi"), DIMS).eval()
    T, B = 10, 4
    hist = torch.randn(T, B, 10, 45)
    depth = _depth_held_for(torch.tensor([5, 1, 2, 5]), T)
    state0 = est.initial_state(B)
    with torch.no_grad():
        out, state_seq = est.forward_sequence(hist, depth, state0, decode=False)
        state = state0
        for t in range(T):
            feat, state = est.step(hist[t], depth[t], state)
            torch.testing.assert_close(feat, est.features(out)[t], rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(state, state_seq, rtol=1e-4, atol=1e-5)

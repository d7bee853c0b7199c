"""Preprocessing: torch normalisation, OpenCV deployment path (hole filling, resize) and their agreement."""

import numpy as np
import pytest
import torch

from sim.raycast_depth import (
    DepthCamera,
    DepthCameraCfg,
    RaycastScene,
    depth_to_mm,
    fill_holes,
    preprocess_depth_cv,
    preprocess_depth_torch,
)

HS = 0.05


def test_preprocess_torch_clips_and_normalises():
    d = torch.tensor([[[0.0, 0.05, 0.1, 1.05], [2.0, 2.5, float("inf"), 0.575]]])
    out = preprocess_depth_torch(d, 0.1, 2.0)
    expected = torch.tensor([[[0.0, 0.0, 0.0, 0.5], [1.0, 1.0, 1.0, 0.25]]])
    torch.testing.assert_close(out, expected, atol=1e-6, rtol=0)
    buf = torch.empty_like(d)
    assert preprocess_depth_torch(d, 0.1, 2.0, out=buf) is buf
    with pytest.raises(ValueError, match="depth_m"):
        preprocess_depth_torch(d[0], 0.1, 2.0)
    with pytest.raises(ValueError, match="near/far"):
        preprocess_depth_torch(d, 2.0, 1.0)


def test_preprocess_cv_validation():
    with pytest.raises(ValueError, match="raw_mm"):
        preprocess_depth_cv(np.zeros((480, 848), np.float32))
    with pytest.raises(ValueError, match="raw_mm"):
        preprocess_depth_cv(np.zeros((480, 848, 1), np.uint16))
    with pytest.raises(ValueError, match="width"):
        preprocess_depth_cv(np.ones((480, 848), np.uint16), width=0)
    with pytest.raises(ValueError, match="hole_fill"):
        preprocess_depth_cv(np.zeros((480, 848), np.uint16), hole_fill="magic")
    with pytest.raises(ValueError, match="interpolation"):
        preprocess_depth_cv(np.ones((480, 848), np.uint16), interpolation="cubic")


def test_nearest_hole_fill_uses_nearest_valid_pixel():
    raw = np.full((480, 848), 1000, np.uint16)
    raw[:, 424:] = 1500
    raw[100:110, 100:140] = 0  # hole inside the 1.0 m region
    raw[300:305, 800:840] = 0  # hole inside the 1.5 m region
    filled = fill_holes(raw.astype(np.float32) * 1e-3, raw == 0, "nearest")
    np.testing.assert_allclose(filled[:, :424], 1.0, atol=1e-6)
    np.testing.assert_allclose(filled[:, 424:], 1.5, atol=1e-6)
    out = preprocess_depth_cv(raw, 0.1, 2.0)
    assert out.shape == (48, 64) and out.dtype == np.float32
    np.testing.assert_allclose(out[:, :30], (1.0 - 0.1) / 1.9, atol=1e-6)
    np.testing.assert_allclose(out[:, 34:], (1.5 - 0.1) / 1.9, atol=1e-6)
    # the "far" policy treats holes as open space; "none" leaves zeros -> near -> 0
    assert preprocess_depth_cv(np.zeros((480, 848), np.uint16), hole_fill="far").min() == 1.0
    assert preprocess_depth_cv(np.zeros((480, 848), np.uint16), hole_fill="none").max() == 0.0
    inp = fill_holes(raw.astype(np.float32) * 1e-3, raw == 0, "inpaint")
    assert abs(float(inp[105, 120]) - 1.0) < 1e-3


def test_torch_and_opencv_paths_agree():
    """A native 848x480 render (same FOV) -> uint16 mm with holes -> OpenCV path ~= 64x48 render -> torch path.

    Tolerances: mm rounding is 0.5 mm / 1.9 m = 2.6e-4; INTER_NEAREST_EXACT samples a native pixel whose centre
    is <= 0.125 native px from the network pixel centre (depth gradient * offset << 1 cm) -> max 1e-2. INTER_AREA
    averages a 13.25 x 10 native footprint: exact up to second order on smooth surfaces (median 1e-3), but a
    pixel straddling a riser averages two depths (<= step depth jump / 1.9 -> max 0.05, few pixels).
    """
    nx = 161
    x = -4.0 + HS * np.arange(nx)
    steps = np.where(x >= 0.8, np.floor((x - 0.8) / 0.3) + 1, 0)
    h = np.repeat((0.1 * steps)[:, None], nx, axis=1).astype(np.float32)
    scene = RaycastScene.from_heightfield(h, HS, (-4.0, -4.0), "cpu")
    pos = torch.tensor([[0.0, 0.1, 0.3]])
    quat = torch.tensor([[0.0, 0.0, 0.0, 1.0]])
    net = DepthCamera(DepthCameraCfg(), scene, 1, "cpu").render(pos, quat)
    native = DepthCamera(DepthCameraCfg(width=848, height=480), scene, 1, "cpu").render(pos, quat)
    t = preprocess_depth_torch(net, 0.1, 2.0)[0].numpy()
    mm = depth_to_mm(native[0].numpy())
    assert mm.shape == (480, 848) and mm.dtype == np.uint16
    rng = np.random.default_rng(0)
    mm[rng.random(mm.shape) < 0.02] = 0  # 2 % dropouts
    mm[200:230, 400:430] = 0  # a blob hole
    area = np.abs(preprocess_depth_cv(mm, 0.1, 2.0, 64, 48, interpolation="area") - t)
    near = np.abs(preprocess_depth_cv(mm, 0.1, 2.0, 64, 48, interpolation="nearest") - t)
    assert 0.05 < t.mean() < 0.95  # the image has content (stairs, ground, far)
    assert np.median(area) < 1e-3 and np.percentile(area, 99) < 0.03 and area.max() < 0.05
    assert near.max() < 1e-2 and near.mean() < 2e-3

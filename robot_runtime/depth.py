"""Depth preprocessing of the deployment path (numpy + OpenCV) and the policy's 2-frame depth buffer.

The network input is clipped, normalised depth in [0, 1] (0 = near, 1 = far). ``preprocess_depth_cv`` turns a
RealSense D435i depth frame (``uint16`` millimetres, 0 = no data) into it; ``DepthBuffer`` holds the last two
frames, older first, as the policy graph's ``depth`` input wants them.
"""

from __future__ import annotations

import cv2
import numpy as np

HOLE_FILLS = ("nearest", "inpaint", "far", "none")
INTERPOLATIONS = {"area": cv2.INTER_AREA, "nearest": cv2.INTER_NEAREST_EXACT}


def check_clip_range(near: float, far: float) -> None:
    """Raise ``ValueError`` unless ``0 <= near < far`` (metres, finite)."""
    if not (np.isfinite(near) and np.isfinite(far)) or not 0.0 <= near < far:
        raise ValueError(f"near/far must satisfy 0 <= near < far, got near={near}, far={far}")


def fill_holes(depth_m: np.ndarray, holes: np.ndarray, method: str = "nearest", far: float = 2.0) -> np.ndarray:
    """Fill ``holes`` (bool mask) of a float32 depth image (m).

    ``nearest``: each hole takes the value of the nearest valid pixel (exact L2 Voronoi fill via
    ``cv2.distanceTransformWithLabels``); ``inpaint``: ``cv2.inpaint`` (Telea, radius 3); ``far``: holes = far
    (treat invalid as open space); ``none``: leave zeros (they clip to near). An image without any valid pixel
    becomes ``far`` everywhere with ``nearest`` and ``inpaint`` (there is no neighbour to copy).
    """
    if method not in HOLE_FILLS:
        raise ValueError(f"hole_fill must be one of {HOLE_FILLS}, got {method!r}")
    if method == "none" or not holes.any():
        return depth_m
    if method == "far":
        out = depth_m.copy()
        out[holes] = far
        return out
    if holes.all():
        return np.full_like(depth_m, far)
    if method == "inpaint":
        return cv2.inpaint(depth_m.astype(np.float32), holes.astype(np.uint8), 3, cv2.INPAINT_TELEA)
    # labels: index of the nearest zero pixel of src (= nearest valid pixel)
    src = holes.astype(np.uint8)
    _, labels = cv2.distanceTransformWithLabels(src, cv2.DIST_L2, 5, labelType=cv2.DIST_LABEL_PIXEL)
    valid = ~holes
    lut = np.zeros(int(labels.max()) + 1, dtype=np.float32)
    lut[labels[valid]] = depth_m[valid]
    return lut[labels]


def preprocess_depth_cv(
    raw_mm: np.ndarray,
    near: float = 0.1,
    far: float = 2.0,
    width: int = 64,
    height: int = 48,
    hole_fill: str = "nearest",
    interpolation: str = "area",
) -> np.ndarray:
    """Deployment preprocessing of a RealSense depth frame.

    Steps: mm -> m; fill holes (zeros) with ``hole_fill``; clip to [near, far]; resize to ``(height, width)``;
    normalise to [0, 1]. ``interpolation="area"`` (``cv2.INTER_AREA``, default) averages every native pixel
    of the footprint (anti-aliased, lower noise, smooth at edges); ``"nearest"`` (``cv2.INTER_NEAREST_EXACT``)
    picks the native pixel at each output pixel centre, i.e. the point sample the simulator renders.

    Args:
        raw_mm: ``np.uint16 (480, 848)`` (any 2-D uint16 accepted) depth in millimetres, 0 = no data.

    Returns:
        ``np.float32 (height, width)`` in [0, 1].
    """
    if not isinstance(raw_mm, np.ndarray) or raw_mm.dtype != np.uint16 or raw_mm.ndim != 2:
        desc = f"{raw_mm.dtype} {raw_mm.shape}" if isinstance(raw_mm, np.ndarray) else type(raw_mm).__name__
        raise ValueError(f"raw_mm must be a 2-D np.uint16 array (480, 848), got {desc}")
    check_clip_range(near, far)
    for name, v in (("width", width), ("height", height)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v <= 0:
            raise ValueError(f"{name} must be a positive int, got {v!r}")
    if interpolation not in INTERPOLATIONS:
        raise ValueError(f"interpolation must be one of {tuple(INTERPOLATIONS)}, got {interpolation!r}")
    holes = raw_mm == 0
    depth = raw_mm.astype(np.float32) * 1.0e-3
    depth = fill_holes(depth, holes, hole_fill, far)
    np.clip(depth, near, far, out=depth)
    small = cv2.resize(depth, (int(width), int(height)), interpolation=INTERPOLATIONS[interpolation])
    return np.clip((small - near) / (far - near), 0.0, 1.0).astype(np.float32)


def depth_to_mm(depth_m: np.ndarray) -> np.ndarray:
    """Metres -> RealSense-style ``uint16`` millimetres (rounded; <= 0 or non-finite -> 0 = no data)."""
    d = np.asarray(depth_m, dtype=np.float64)
    mm = np.where(np.isfinite(d) & (d > 0), np.round(d * 1000.0), 0.0)
    return np.clip(mm, 0, 65535).astype(np.uint16)


class DepthBuffer:
    """The policy's ``depth`` input: the last ``frames`` normalised depth frames, older first.

    The first frame after a ``clear`` fills every slot (the training reset rule); each later ``push`` drops the
    oldest frame and appends the new one.

    Args:
        height, width: frame size in pixels (the policy resolution).
        frames: number of slots (2 for the KiVi graph).
    """

    def __init__(self, height: int, width: int, frames: int = 2):
        for name, v in (("height", height), ("width", width), ("frames", frames)):
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v <= 0:
                raise ValueError(f"DepthBuffer {name} must be a positive int, got {v!r}")
        self.shape = (int(frames), int(height), int(width))
        self._buf = np.zeros((1, *self.shape), np.float32)
        self.pushes = 0

    @property
    def empty(self) -> bool:
        """True until the first ``push`` after construction or ``clear``."""
        return self.pushes == 0

    def clear(self) -> None:
        """Forget every frame: the next ``push`` fills all slots."""
        self._buf[:] = 0.0
        self.pushes = 0

    def push(self, frame: np.ndarray) -> None:
        """Add one normalised frame ``(height, width)`` in [0, 1] (float, finite)."""
        f = np.asarray(frame, dtype=np.float32)
        if f.shape != self.shape[1:]:
            raise ValueError(f"depth frame must have shape {self.shape[1:]}, got {f.shape}")
        if not np.isfinite(f).all() or f.min() < 0.0 or f.max() > 1.0:
            bad = "non-finite values" if not np.isfinite(f).all() else f"values in [{f.min():.3g}, {f.max():.3g}]"
            raise ValueError(f"depth frame must be normalised to [0, 1], got {bad}")
        if self.pushes == 0:
            self._buf[0] = f
        else:
            self._buf[0, :-1] = self._buf[0, 1:]
            self._buf[0, -1] = f
        self.pushes += 1

    def array(self) -> np.ndarray:
        """``(1, frames, height, width)`` float32, older first (a copy)."""
        if self.empty:
            raise RuntimeError("depth buffer is empty: push a frame first")
        return self._buf.copy()

"""Animated USD of a rollout via Newton's ``ViewerUSD`` (time-sampled transforms of every shape, the terrain
as a static mesh). Open the ``.usda``/``.usdc`` in any USD viewer (usdview, Omniverse, Blender)."""

from __future__ import annotations

from pathlib import Path


class UsdRecorder:
    """``record(state, t)`` per frame, then ``close()`` (writes the stage)."""

    def __init__(self, model, path: str | Path, fps: float):
        from newton.viewer import ViewerUSD

        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.viewer = ViewerUSD(str(self.path), fps=int(round(fps)), up_axis="Z", num_frames=None)
        self.viewer.set_model(model)
        self.frames = 0

    def record(self, state, t: float) -> None:
        self.viewer.begin_frame(float(t))
        self.viewer.log_state(state)
        self.viewer.end_frame()
        self.frames += 1

    def close(self) -> None:
        self.viewer.close()

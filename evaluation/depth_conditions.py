"""The depth conditions of the power evaluation: clean depth, each corruption alone, and all of them at once.

Every condition is a :class:`sim.raycast_depth.DepthDisturbanceCfg` (the sensor's own disturbance model: nothing
here adds physics or rendering). The single corruptions take the strength they have in ``corrupted_vision_cfg``
(beyond ``DepthDisturbanceCfg.eval()`` and far beyond training), except where the scenario tests define the
failure: tall grass is the tall-grass test's structured grass on every render, full block is the blocked-camera
test's fully occluded image on every render.

| condition | disturbance (per render unless noted) |
|---|---|
| clean | none |
| noise | Gaussian depth noise, std 0.06 m, every render |
| shake | camera rotation, each axis uniform in +-8 deg, every render |
| occlusion | 6 rectangles up to 0.5 of the image side (filled with 0 m), on 60 % of renders |
| latency | 0-3 extra policy steps (0-60 ms) of delivery delay per env, drawn at every reset |
| tall_grass | 24 blades 1-4 px wide, tops at 40-100 % of the image height, 0.1-0.5 m deep, every render |
| full_block | the whole image at the near value (normalises to 0), every render |
| combined | ``corrupted_vision_cfg()``: all of the above at once (grass on 30 %, blocked on 5 % of renders) and 10 % |
|  | pixel dropout |
"""

from __future__ import annotations

from collections.abc import Callable

from evaluation.eval_env import corrupted_vision_cfg, tall_grass_cfg
from sim.raycast_depth import DepthDisturbanceCfg
from sim.raycast_depth.disturbances import FullBlockCfg, LatencyCfg, NoiseCfg, OcclusionCfg, ShakeCfg

DEPTH_CONDITIONS: dict[str, tuple[str, Callable[[], DepthDisturbanceCfg]]] = {
    "clean": ("clean depth", DepthDisturbanceCfg.none),
    "noise": ("Gaussian noise, std 0.06 m", lambda: DepthDisturbanceCfg(noise=NoiseCfg(prob=1.0, std=0.06))),
    "shake": ("camera shake +-8 deg", lambda: DepthDisturbanceCfg(shake=ShakeCfg(prob=1.0, max_deg=8.0))),
    "occlusion": (
        "6 patches up to 0.5 of the image on 60 % of frames",
        lambda: DepthDisturbanceCfg(occlusion=OcclusionCfg(prob=0.6, num_patches=6, max_size=0.5)),
    ),
    "latency": (
        "0-3 policy steps extra latency",
        lambda: DepthDisturbanceCfg(latency=LatencyCfg(prob=1.0, max_extra_steps=3)),
    ),
    "tall_grass": ("tall grass on every frame", lambda: DepthDisturbanceCfg(tall_grass=tall_grass_cfg())),
    "full_block": (
        "camera fully blocked",
        lambda: DepthDisturbanceCfg(full_block=FullBlockCfg(prob=1.0, value="near")),
    ),
    "combined": ("all corruptions at once (corrupted_vision_cfg)", corrupted_vision_cfg),
}
"""``{name: (one-line description, factory)}``, in the order of the figure."""

CONDITION_NAMES: tuple[str, ...] = tuple(DEPTH_CONDITIONS)


def condition_names() -> list[str]:
    return list(CONDITION_NAMES)


def condition_cfg(name: str) -> DepthDisturbanceCfg:
    """A fresh :class:`DepthDisturbanceCfg` of condition ``name``.

    Raises:
        KeyError: unknown condition (the message lists the known ones).
    """
    if name not in DEPTH_CONDITIONS:
        raise KeyError(f"unknown depth condition '{name}'; known conditions: {', '.join(CONDITION_NAMES)}")
    return DEPTH_CONDITIONS[name][1]()


def condition_description(name: str) -> str:
    return DEPTH_CONDITIONS[name][0]

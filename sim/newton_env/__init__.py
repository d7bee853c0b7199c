"""Newton vectorized env of the Lite3 (see docs/ARCHITECTURE.md for the observation contract).

``KiViEnv`` and ``SimulationError`` are imported on first use: importing the configs (``sim.newton_env.config``,
``sim.newton_env.observation_layout``) loads no Warp."""

from sim.newton_env.config import (
    CommandsCfg,
    EnvCfg,
    ObservationCfg,
    RobotCfg,
    SimCfg,
    TerminationCfg,
    TerrainSceneCfg,
)
from sim.newton_env.randomization import RandomizationCfg
from sim.newton_env.rewards import PAPER_REWARD_WEIGHTS, RewardsCfg

__all__ = [
    "CommandsCfg",
    "EnvCfg",
    "KiViEnv",
    "ObservationCfg",
    "PAPER_REWARD_WEIGHTS",
    "RandomizationCfg",
    "RewardsCfg",
    "RobotCfg",
    "SimCfg",
    "SimulationError",
    "TerminationCfg",
    "TerrainSceneCfg",
]


_FROM_ENV = ("KiViEnv", "SimulationError")


def __getattr__(name: str):
    if name in _FROM_ENV:
        from sim.newton_env import env

        return getattr(env, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")

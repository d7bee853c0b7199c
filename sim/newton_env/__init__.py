"""Newton vectorized env of the Lite3 (see docs/ARCHITECTURE.md for the observation contract)."""

from sim.newton_env.config import (
    CommandsCfg,
    EnvCfg,
    ObservationCfg,
    RobotCfg,
    SimCfg,
    TerminationCfg,
    TerrainSceneCfg,
)
from sim.newton_env.env import KiViEnv, SimulationError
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

"""KiVi learning: estimator, actor model, PPO extension and runner built on rsl-rl-lib 5.x."""

from learning.checkpoint import CheckpointMismatchError
from learning.kivi_ppo import KiViPPO
from learning.models import FEATURE_KEY, KiViActor
from learning.runner_cfg import KiViRunner, make_runner, make_train_cfg
from learning.variants import VARIANTS, get_variant, obs_groups_for, variant_names

__all__ = [
    "FEATURE_KEY",
    "VARIANTS",
    "CheckpointMismatchError",
    "KiViActor",
    "KiViPPO",
    "KiViRunner",
    "get_variant",
    "make_runner",
    "make_train_cfg",
    "obs_groups_for",
    "variant_names",
]

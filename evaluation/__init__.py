"""Evaluation of trained (or untrained) policies: checkpoint I/O, eval envs, power under corrupted vision,
scenario tests (paper Table III in simulation). See ``scripts/evaluate.py`` and ``scripts/play.py``."""

from evaluation.eval_env import EvalEnv, corrupted_vision_cfg, make_eval_env
from evaluation.policy_io import EvalInputError, LoadedPolicy, load_policy, resolve_checkpoints

__all__ = [
    "EvalEnv",
    "EvalInputError",
    "LoadedPolicy",
    "corrupted_vision_cfg",
    "load_policy",
    "make_eval_env",
    "resolve_checkpoints",
]

"""Evaluation of trained (or untrained) policies: checkpoint discovery and loading (``policy_io``), eval envs
(``eval_env``), the scenario tests (paper Table III in simulation: ``scenarios``, ``scenario_report``, ``stats``),
joint power under clean and corrupted depth (``power``, ``depth_conditions``, ``power_report``), rollouts, the
progress bar and the finished-job cells behind ``--resume``. See ``scripts/evaluate.py`` and ``scripts/play.py``."""

from evaluation.eval_env import EvalEnv, corrupted_vision_cfg, make_eval_env
from evaluation.policy_io import EvalInputError, LoadedPolicy, load_policy, resolve_checkpoints, select_checkpoints

__all__ = [
    "EvalEnv",
    "EvalInputError",
    "LoadedPolicy",
    "corrupted_vision_cfg",
    "load_policy",
    "make_eval_env",
    "resolve_checkpoints",
    "select_checkpoints",
]

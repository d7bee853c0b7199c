"""KiVi estimator: kinesthetic (history) + visuospatial (depth, memory transformer) modules."""

from learning.estimator.config import (
    DEFAULT_ESTIMATOR_GROUPS,
    EstimatorCfg,
    EstimatorDims,
    EstimatorLossCfg,
    EstimatorTrainCfg,
)
from learning.estimator.estimator import Estimator
from learning.estimator.kinesthetic import KinestheticModule
from learning.estimator.losses import estimator_loss, kl_standard_normal
from learning.estimator.memory_transformer import MemoryTransformer
from learning.estimator.rollout import EstimatorRollout
from learning.estimator.trainer import EstimatorTrainer
from learning.estimator.visuospatial import DepthTokenizer, VisuospatialModule

__all__ = [
    "DEFAULT_ESTIMATOR_GROUPS",
    "DepthTokenizer",
    "Estimator",
    "EstimatorCfg",
    "EstimatorDims",
    "EstimatorLossCfg",
    "EstimatorRollout",
    "EstimatorTrainCfg",
    "EstimatorTrainer",
    "KinestheticModule",
    "MemoryTransformer",
    "VisuospatialModule",
    "estimator_loss",
    "kl_standard_normal",
]

"""Performance machinery: captured CUDA graphs, static buffers, the overlapped estimator update.

Nothing here is part of the KiVi method. Each option changes how fast an iteration runs, not what it computes: the
plain paths in ``learning/kivi_ppo.py`` and ``learning/estimator/`` are the algorithm, and the tests check every
option here against them. Which options a run uses is decided in one place, :mod:`learning.acceleration.config`
(:class:`AccelerationCfg`): the ``fast`` preset (all of them) is the scripts' default on CUDA, ``eager`` (none) on
the CPU and with ``--eager``; ``scripts/benchmark_parity.py`` checks that both learn the same. In the config
classes (``EstimatorTrainCfg``, ``KiViPPO``) every option is off by default. Each one's switch (config field /
``scripts/train.py`` flag, which overrides the preset):

- :mod:`learning.acceleration.graphed_step` (:class:`GraphedGradStep`): the estimator's gradient step on static
  buffers as one captured CUDA graph. ``EstimatorTrainCfg.cuda_graph`` / ``--estimator-cuda-graph``.
- :mod:`learning.acceleration.overlap` (:class:`OverlappedEstimatorUpdate`): the estimator update in a worker thread
  during the next rollout, the policy acting with estimator weights one update behind.
  ``EstimatorTrainCfg.overlap`` / ``--estimator-overlap``; the rollout on a high-priority CUDA stream:
  ``EstimatorTrainCfg.overlap_priority`` / ``--estimator-overlap priority``.
- :mod:`learning.acceleration.graphed_ppo_update` (:class:`GraphedPPOUpdate`): rsl-rl's PPO mini-batch step as one
  captured CUDA graph, the adaptive learning rate on the device. ``KiViPPO(cuda_graph_update=True)`` /
  ``--ppo-cuda-graph``.
- :mod:`learning.acceleration.graphed_call` (:class:`GraphedCall`): the rollout's policy step (acting estimator,
  actor, critic, action sample) replayed as one captured CUDA graph per input shape.
  ``KiViPPO(cuda_graph_act=True)`` / ``--act-cuda-graph``. Also holds the capture helpers the other graphs use.
- Support, no switch of its own: :mod:`learning.acceleration.graph_reads` (:class:`GraphReads`, checks before every
  replay that no tensor a graph reads was rebound) and :mod:`learning.acceleration.in_place_normalization`
  (rsl-rl's observation normaliser updated in place, always used: identical statistics, stable addresses).

Deliberately no imports here: ``learning.acceleration.graphed_step`` and ``overlap`` import ``learning.estimator``,
whose modules import ``in_place_normalization`` from this package; import each module by its full name.
"""

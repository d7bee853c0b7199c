"""Differentiable hanging-Lite3 rollouts on Newton's SolverFeatherstone and gradient-based identification of the
joints' armature, viscous damping, Coulomb friction and motor strength from recorded trajectories (docs/SYSID.md).

This is a second backend of the same robot description (``robots/lite3.usd``, ``sim.lite3``); the training env
stays on MuJoCo-Warp and does not import this package.
"""

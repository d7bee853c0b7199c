"""Simulation: the Lite3 description, the Newton env (``sim.newton_env``) and Warp ray-casting
(``sim.raycast_depth``)."""

import os

# Torch's OpenMP workers spin-wait by default and starve Warp's CPU kernels on small machines (seen: 100x slower
# elementwise ops on 2 cores). Passive waiting costs nothing measurable on the GPU path. Only effective if set
# before torch is first imported; the scripts and tests import ``sim`` first.
os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

"""Confidence intervals for success counts (the scenario table's cells).

A cell of Table III is ``k`` successes in ``n`` independent trials. Its 95 % interval is the Wilson score interval
(Wilson 1927; without continuity correction, Newcombe 1998's method 3)::

    p = k / n,  z = 1.959964 (the 97.5 % normal quantile)
    centre = (p + z^2 / (2 n)) / (1 + z^2 / n)
    half   = z / (1 + z^2 / n) * sqrt(p (1 - p) / n + z^2 / (4 n^2))
    [centre - half, centre + half]

Unlike the normal (Wald) interval it stays inside [0, 1] and does not collapse to a point at 0/n or n/n (5/5 gives
[0.566, 1], 0/20 gives [0, 0.161]), which matters for the paper's 5-trial cells and for 0/200 cells.
"""

from __future__ import annotations

import math

Z_95 = 1.959963984540054
"""The 97.5 % quantile of the standard normal distribution (two-sided 95 %)."""


def wilson_interval(successes: int, trials: int, z: float = Z_95) -> tuple[float, float]:
    """Wilson score interval ``(low, high)`` (fractions in [0, 1]) for ``successes`` of ``trials``.

    Raises:
        ValueError: ``trials`` < 1, ``successes`` outside [0, trials], non-integer counts or ``z`` <= 0.
    """
    for name, v in (("successes", successes), ("trials", trials)):
        if isinstance(v, bool) or not isinstance(v, int):
            raise ValueError(f"{name} must be an int, got {v!r}")
    if trials < 1:
        raise ValueError(f"trials must be >= 1, got {trials}")
    if not 0 <= successes <= trials:
        raise ValueError(f"successes must lie in [0, {trials}], got {successes}")
    if not (isinstance(z, (int, float)) and math.isfinite(z) and z > 0):
        raise ValueError(f"z must be a finite number > 0, got {z!r}")
    n, p, z2 = float(trials), successes / trials, z * z
    denom = 1.0 + z2 / n
    centre = (p + z2 / (2.0 * n)) / denom
    half = z / denom * math.sqrt(p * (1.0 - p) / n + z2 / (4.0 * n * n))
    low, high = centre - half, centre + half
    # exact at the ends (rounding would otherwise leave 1e-17 below 0 or above 1)
    return (0.0 if successes == 0 else max(0.0, low), 1.0 if successes == trials else min(1.0, high))

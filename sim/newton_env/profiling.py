"""Where an env step's time goes: named sections timed with device synchronisation (off by default).

``env.profiler = StepProfiler(device)`` turns it on; every ``env.step`` then synchronises the device at the
section boundaries (which slows the step: use it to find the expensive parts, not to measure throughput).
"""

from __future__ import annotations

import time
from contextlib import contextmanager

from sim.runtime import synchronize


class StepProfiler:
    """Accumulates wall time per named section, in milliseconds per step."""

    def __init__(self, device: str):
        self.device = str(device)
        self.totals: dict[str, float] = {}
        self.steps = 0

    def _sync(self) -> None:
        synchronize(self.device)

    @contextmanager
    def section(self, name: str):
        self._sync()
        t0 = time.perf_counter()
        yield
        self._sync()
        self.totals[name] = self.totals.get(name, 0.0) + (time.perf_counter() - t0)

    def table(self) -> dict[str, float]:
        """Mean ms per step of each section (in step order) and the sum of the top-level ones.

        Names with a ``/`` are sub-sections of the part before the slash (already inside its time).
        """
        n = max(self.steps, 1)
        out = {name: round(1e3 * t / n, 4) for name, t in self.totals.items()}
        out["total"] = round(sum(v for k, v in out.items() if "/" not in k), 4)
        return out

    def markdown(self) -> str:
        rows = self.table()
        total = rows["total"] or 1.0
        lines = ["| part of the step | ms / step | share |", "|---|---|---|"]
        lines += [f"| {'&nbsp;&nbsp;' if '/' in k else ''}{k} | {v:.3f} | {100 * v / total:.0f} % |"
                  for k, v in rows.items() if k != "total"]
        lines.append(f"| total | {rows['total']:.3f} | 100 % |")
        return "\n".join(lines)

"""A plain-text progress bar on stderr over the jobs of an evaluation (test x variant, or condition x variant).

The unit is a policy step of one job (a rollout of all its parallel trials), so the bar and the time estimate move
while a long rollout runs. On a terminal the line is redrawn in place (``\\r``, at most every 0.25 s); otherwise
(a log file, a remote call) one line is printed per finished job and at most every 30 s, so a log stays short.
Only host-side integers are read: updating the bar never synchronises with the GPU.
"""

from __future__ import annotations

import sys
import time
from typing import TextIO


def _clock(seconds: float) -> str:
    s = int(round(max(seconds, 0.0)))
    h, rem = divmod(s, 3600)
    m, s = divmod(rem, 60)
    return f"{h}h{m:02d}m{s:02d}s" if h else (f"{m}m{s:02d}s" if m else f"{s}s")


class ProgressBar:
    """Progress over ``num_jobs`` jobs of ``steps_per_job`` policy steps each.

    Usage::

        bar = ProgressBar("scenarios", num_jobs=8, steps_per_job=1000)
        bar.start_job("tall_grass x gru")
        for k in range(1000): ...; bar.step()
        bar.end_job("37/200")          # jobs answered from a cache: bar.skip_job(label, note)
        bar.close()
    """

    WIDTH = 24
    TTY_INTERVAL_S = 0.25
    LOG_INTERVAL_S = 30.0

    def __init__(
        self,
        tag: str,
        num_jobs: int,
        steps_per_job: int,
        stream: TextIO | None = None,
        enabled: bool = True,
        clock=time.perf_counter,
    ) -> None:
        self.tag, self.num_jobs, self.steps_per_job = tag, max(int(num_jobs), 0), max(int(steps_per_job), 1)
        self.stream = stream if stream is not None else sys.stderr
        self.enabled = enabled
        self.clock = clock
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.jobs_done = 0
        self.jobs_skipped = 0
        self.step_in_job = 0
        self.label = ""
        self.t0 = clock()
        self._last_draw = self.t0  # a log gets its first line after LOG_INTERVAL_S (or a finished job)
        self._drawn = False

    @property
    def fraction(self) -> float:
        """Share of the work done, in [0, 1] (a job answered from the cache counts as done)."""
        if self.num_jobs == 0:
            return 1.0
        return min(1.0, (self.jobs_done + self.step_in_job / self.steps_per_job) / self.num_jobs)

    def line(self) -> str:
        """The current progress line (no newline)."""
        f = self.fraction
        fill = int(round(f * self.WIDTH))
        elapsed = self.clock() - self.t0
        # the time left extrapolates from the jobs run here (cached ones took no time)
        run = self.jobs_done - self.jobs_skipped + self.step_in_job / self.steps_per_job
        left = self.num_jobs - self.jobs_done - self.step_in_job / self.steps_per_job
        eta = f", ~{_clock(elapsed / run * left)} left" if run > 0 and left > 0 else ""
        job = f" {self.label} step {self.step_in_job}/{self.steps_per_job}" if self.label else ""
        return (
            f"[{self.tag}] [{'#' * fill}{'.' * (self.WIDTH - fill)}] {100 * f:3.0f}% "
            f"job {min(self.jobs_done + (1 if self.label else 0), self.num_jobs)}/{self.num_jobs}{job}, "
            f"{_clock(elapsed)} elapsed{eta}"
        )

    def _write(self, text: str, newline: bool) -> None:
        if not self.enabled:
            return
        if self.tty:
            self.stream.write("\r\033[K" + text + ("\n" if newline else ""))
        else:
            self.stream.write(text + "\n")
        self.stream.flush()
        self._drawn = not newline

    def _draw(self, force: bool = False) -> None:
        now = self.clock()
        interval = self.TTY_INTERVAL_S if self.tty else self.LOG_INTERVAL_S
        if force or now - self._last_draw >= interval:
            self._last_draw = now
            self._write(self.line(), newline=False if self.tty else True)

    def start_job(self, label: str) -> None:
        """A job begins (``label``: e.g. ``"tall_grass x gru"``)."""
        self.label, self.step_in_job = label, 0
        if self.tty:
            self._draw(force=True)

    def step(self, n: int = 1) -> None:
        """``n`` policy steps of the current job are done."""
        self.step_in_job = min(self.step_in_job + n, self.steps_per_job)
        self._draw()

    def _finish(self, note: str, skipped: bool) -> None:
        label = self.label
        self.jobs_done = min(self.jobs_done + 1, self.num_jobs)
        self.jobs_skipped += int(skipped)
        self.label, self.step_in_job = "", 0
        done = f"[{self.tag}] job {self.jobs_done}/{self.num_jobs} {label}: {note}" if note else ""
        if done:
            self._write(done, newline=True)
        self._last_draw = self.clock()
        if self.tty and self.jobs_done < self.num_jobs:
            self._draw(force=True)

    def end_job(self, note: str = "") -> None:
        """The current job is done; ``note`` (e.g. its result) is printed with it."""
        self._finish(note, skipped=False)

    def skip_job(self, label: str, note: str = "") -> None:
        """A job that needs no rollout (its result was cached, or the variant shares another job's)."""
        self.label = label
        self._finish(note, skipped=True)

    def close(self) -> None:
        """End the bar's line (on a terminal) and print the total time."""
        self._write(f"[{self.tag}] {self.jobs_done}/{self.num_jobs} jobs in {_clock(self.clock() - self.t0)}", True)

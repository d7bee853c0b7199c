"""``sim.runtime.seconds_per_call``: the synchronised timer the benchmarks and ``physics_breakdown`` share."""

import time

import pytest

from sim.runtime import seconds_per_call


def test_seconds_per_call_is_the_best_run_with_before_untimed():
    """Every run calls ``before`` once (outside the timing) and ``fn`` ``calls`` times; the slow first run (as if
    preempted) does not count, and neither does the slow ``before``."""
    log = []

    def before():
        log.append("before")
        time.sleep(0.05)

    def fn():
        log.append("call")
        time.sleep(0.05 if log.count("before") == 1 else 0.001)

    t = seconds_per_call(fn, calls=2, device="cpu", repeats=3, before=before)
    assert log == ["before", "call", "call"] * 3
    assert 0.001 <= t < 0.01  # the fast runs' 1 ms a call: the first run's 50 ms (a mean: 17 ms), before() left out
    single = seconds_per_call(fn, calls=2, device="cpu")  # one run: its own mean
    assert 0.001 <= single < 0.025 and log.count("before") == 3


@pytest.mark.parametrize("calls, repeats", [(0, 1), (1, 0)])
def test_seconds_per_call_rejects_empty_runs(calls, repeats):
    with pytest.raises(ValueError, match=f"calls={calls}, repeats={repeats}"):
        seconds_per_call(lambda: None, calls=calls, device="cpu", repeats=repeats)

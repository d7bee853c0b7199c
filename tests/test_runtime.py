"""``sim.runtime.seconds_per_call``: the synchronised timer the benchmarks and ``physics_breakdown`` share.

The timer's clock is a fake (``time.perf_counter`` patched) that only the test's ``fn`` and ``before`` advance, so
the tests check what the timer does (calls, synchronisations, which interval it keeps), never the machine's speed.
"""

import time

import pytest

import sim.runtime
from sim.runtime import seconds_per_call


class FakeClock:
    """``time.perf_counter`` stand-in: returns ``now``, logging each read; the test advances ``now``."""

    def __init__(self, log: list) -> None:
        self.now = 100.0
        self.log = log

    def __call__(self) -> float:
        self.log.append("clock")
        return self.now


@pytest.fixture
def timer(monkeypatch):
    """The log of what ``seconds_per_call`` does, and its fake clock; ``synchronize`` logs ``("sync", device)``."""
    log: list = []
    clock = FakeClock(log)
    monkeypatch.setattr(time, "perf_counter", clock)
    monkeypatch.setattr(sim.runtime, "synchronize", lambda device: log.append(("sync", device)))
    return log, clock


def test_seconds_per_call_is_the_best_run_with_before_untimed(timer):
    """Every run calls ``before`` once (outside the timing) and ``fn`` ``calls`` times between two synchronisations
    and two clock reads; the result is the fastest run's time over ``calls``: a slow first run (as if preempted)
    does not count, and neither does the slow ``before``."""
    log, clock = timer
    run_seconds_per_call = iter([0.05, 0.002, 0.001])  # run 1 slow, run 3 the fastest
    per_call = []

    def before():
        log.append("before")
        clock.now += 10.0  # untimed: must not show in the result
        per_call.append(next(run_seconds_per_call))

    def fn():
        log.append("call")
        clock.now += per_call[-1]

    t = seconds_per_call(fn, calls=2, device="cuda:1", repeats=3, before=before)
    sync = ("sync", "cuda:1")
    assert log == ["before", sync, "clock", "call", "call", sync, "clock"] * 3
    assert t == pytest.approx(0.001)  # min over runs of (run time / calls), not a mean (0.0177)


def test_seconds_per_call_one_run_is_its_mean(timer):
    """With the default ``repeats=1`` and no ``before``: one synchronised run, the mean time of its calls."""
    log, clock = timer
    steps = iter([0.003, 0.001, 0.002])

    def fn():
        log.append("call")
        clock.now += next(steps)

    t = seconds_per_call(fn, calls=3, device="cpu")
    sync = ("sync", "cpu")
    assert log == [sync, "clock", "call", "call", "call", sync, "clock"]
    assert t == pytest.approx(0.002)


def test_seconds_per_call_synchronises_after_the_calls_before_reading_the_clock(timer, monkeypatch):
    """Work still queued on the device when the last call returns is timed: the closing synchronisation comes before
    the closing clock read (a fake ``synchronize`` that takes 1 s shows up in the result)."""
    log, clock = timer

    def slow_sync(device):
        log.append(("sync", device))
        clock.now += 1.0

    monkeypatch.setattr(sim.runtime, "synchronize", slow_sync)
    t = seconds_per_call(lambda: None, calls=4, device="cpu")
    assert t == pytest.approx(1.0 / 4)  # the opening sync's second is before the first clock read, the closing one in


def test_seconds_per_call_runs_the_real_synchronize(monkeypatch):
    """With the real clock and ``synchronize`` (Warp's CPU device): two synchronisations a run, a finite time."""
    real, devices, calls = sim.runtime.synchronize, [], []

    def spy(device):
        devices.append(device)
        real(device)

    monkeypatch.setattr(sim.runtime, "synchronize", spy)
    t = seconds_per_call(lambda: calls.append(1), calls=3, device="cpu", repeats=2)
    assert len(calls) == 6 and devices == ["cpu"] * 4 and 0.0 <= t < float("inf")


@pytest.mark.parametrize("calls, repeats", [(0, 1), (1, 0)])
def test_seconds_per_call_rejects_empty_runs(calls, repeats):
    with pytest.raises(ValueError, match=f"calls={calls}, repeats={repeats}"):
        seconds_per_call(lambda: None, calls=calls, device="cpu", repeats=repeats)


def test_source_commit_takes_kivi_commit_over_the_checkout(monkeypatch):
    from sim.runtime import source_commit

    monkeypatch.delenv("KIVI_COMMIT", raising=False)
    found = source_commit()
    assert found and found != "d00d1e5"
    monkeypatch.setenv("KIVI_COMMIT", "d00d1e5")
    assert source_commit() == "d00d1e5"

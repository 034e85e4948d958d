"""transport.realtime.RealTimeLoop on a deterministic clock: rate, overruns, bounded catch-up.

The clock is simulated (the loop takes any clock and wait), so the counts are exact and the
test does not depend on the machine's load."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from transport.realtime import RealTimeLoop, Trigger


class SimulatedTime:
    """A clock that advances only when the loop waits or a tick works."""

    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now

    def wait(self, timeout_s: float) -> None:
        self.now += timeout_s


def run_ticks(loop: RealTimeLoop, clock: SimulatedTime, work_s: list[float]) -> list[float]:
    """Run one tick per entry of work_s (each taking that long); returns the loop times at
    which the ticks started."""
    started: list[float] = []

    def tick() -> bool:
        started.append(loop.loop_time_s())
        clock.now += work_s[len(started) - 1]
        return len(started) < len(work_s)

    loop.run(threading.Event(), tick, wait=clock.wait)
    return started


def test_ticks_run_at_the_rate_when_they_fit_in_the_period() -> None:
    clock = SimulatedTime()
    loop = RealTimeLoop(0.02, clock=clock)
    started = run_ticks(loop, clock, [0.005] * 10)
    assert started == pytest.approx([0.02 * k for k in range(10)])
    assert loop.overruns == 0 and loop.slipped_s == 0.0


def test_a_long_tick_is_an_overrun_and_its_lag_is_dropped_not_caught_up() -> None:
    clock = SimulatedTime()
    loop = RealTimeLoop(0.02, max_lag_s=0.02, clock=clock)
    started = run_ticks(loop, clock, [0.005, 0.1, 0.005, 0.005, 0.005])
    assert loop.overruns == 1
    assert loop.slipped_s == pytest.approx(0.1 + 0.02 - 0.04)  # ended at 0.12, due at 0.04
    # the next tick runs at once, then the rate resumes: no burst of missed ticks
    assert started[2:] == pytest.approx([0.04, 0.06, 0.08])


def test_a_lag_within_max_lag_is_caught_up() -> None:
    clock = SimulatedTime()
    loop = RealTimeLoop(0.02, max_lag_s=0.1, clock=clock)
    started = run_ticks(loop, clock, [0.005, 0.05, 0.001, 0.001, 0.001, 0.001])
    assert loop.slipped_s == 0.0 and loop.overruns == 2
    # the 50 ms tick ends at 0.07: the two ticks due at 0.04 and 0.06 run back to back
    assert started == pytest.approx([0.0, 0.02, 0.07, 0.071, 0.08, 0.1])


def test_an_early_wake_runs_the_tick_without_moving_the_schedule() -> None:
    clock = SimulatedTime()
    loop = RealTimeLoop(0.02, clock=clock)
    wakes = iter([0.005])  # the first wait returns after 5 ms (a datagram)

    def wait(timeout_s: float) -> None:
        clock.now += min(next(wakes, timeout_s), timeout_s)

    started: list[float] = []

    def tick() -> bool:
        started.append(loop.loop_time_s())
        return len(started) < 4

    loop.run(threading.Event(), tick, wait=wait)
    assert started == pytest.approx([0.0, 0.005, 0.02, 0.04])
    assert loop.ticks == 3  # the early tick is not a scheduled one


class ScriptedTrigger(Trigger):
    """Samples arriving at scripted loop times, on the simulated clock: wait() advances the
    clock to the next arrival (True) or by the whole timeout (False)."""

    def __init__(self, clock: SimulatedTime, arrivals: list[float]) -> None:
        super().__init__(clock)
        self.sim = clock
        self.arrivals = [clock.now + t for t in arrivals]
        self.pending: float | None = None

    def wait(self, timeout_s: float) -> bool:
        if self.pending is not None:
            return True
        if self.arrivals and self.arrivals[0] <= self.sim.now + timeout_s:
            self.sim.now = max(self.sim.now, self.arrivals[0])
            self.pending = self.arrivals.pop(0)
            return True
        self.sim.now += timeout_s
        return False

    def take(self) -> float | None:
        """As Trigger.take: the newest arrival since the last take (they coalesce)."""
        pending, self.pending = self.pending, None
        while self.arrivals and self.arrivals[0] <= self.sim.now + 1e-9:
            pending = self.arrivals.pop(0)
        return pending


def run_triggered(arrivals: list[float], work_s: float, ticks: int,
                  ) -> tuple[RealTimeLoop, list[float]]:
    clock = SimulatedTime()
    start = clock.now
    loop = RealTimeLoop(0.02, clock=clock)
    trigger = ScriptedTrigger(clock, arrivals)
    started: list[float] = []

    def tick() -> bool:
        started.append(clock.now - start)
        clock.now += work_s
        return len(started) < ticks

    loop.run_on_trigger(threading.Event(), tick, trigger, wait=clock.wait)
    return loop, started


def test_each_sample_releases_a_step_at_once_and_the_timer_takes_over_when_they_stop() -> None:
    # samples every 20 ms for 0.1 s, then none: steps at each sample, then the timer's after
    # 1.5 periods and at the rate from there
    loop, started = run_triggered([0.02 * k for k in range(1, 6)], 0.002, 8)
    assert started == pytest.approx([0.02, 0.04, 0.06, 0.08, 0.10, 0.13, 0.15, 0.17])
    assert loop.timer_ticks == 3 and loop.ticks == 8 and loop.overruns == 0
    # steps that stall 0.2 s: each is a miss and its lateness beyond one period is slipped
    # time; the timer step after the first is due when it starts, not when it was scheduled
    loop, started = run_triggered([0.02, 0.5], 0.2, 2)
    assert started == pytest.approx([0.02, 0.22]) and loop.timer_ticks == 1
    assert loop.overruns == 2 and loop.slipped_s == pytest.approx(0.36)


def test_a_sensor_at_the_rate_whose_period_jitters_is_rarely_held_back() -> None:
    # samples at 50 Hz whose every period is 16-24 ms (a random walk around the rate, the
    # worst case for a bucket at the rate): more than 90 % of the steps start when their
    # sample arrives (6.5 % held back here; the earlier bucket of 1.5 ticks: 34 %)
    held_back = 0
    for seed in range(20):
        rng = np.random.default_rng(seed)
        arrivals = np.cumsum(0.02 + rng.uniform(-0.004, 0.004, 150))
        loop, started = run_triggered(list(arrivals), 0.002, 140)
        on_arrival = np.isclose(np.array(started)[:, None], arrivals[None, :], atol=1e-9)
        held_back += len(started) - int(on_arrival.any(axis=1).sum())
        assert loop.timer_ticks == 0
    assert held_back < 0.10 * 20 * 140


def test_samples_faster_than_the_rate_run_at_the_rate_and_a_late_step_is_a_miss() -> None:
    # two samples 5 ms apart: the second waits for the minimum spacing (0.5 periods)
    loop, started = run_triggered([0.02, 0.025], 0.002, 2)
    assert started == pytest.approx([0.02, 0.03])
    assert loop.timer_ticks == 0 and loop.overruns == 0
    # a 100 Hz sensor: steps 0.5 periods apart while the bucket's credit lasts, then at
    # the rate (50 Hz): never faster than the rate for long
    loop, started = run_triggered([0.005 + 0.01 * k for k in range(1, 81)], 0.002, 30)
    gaps = np.diff(started)
    assert gaps.min() >= 0.01 - 1e-9
    assert gaps[-10:] == pytest.approx([0.02] * 10)
    assert loop.timer_ticks == 0 and loop.overruns == 0
    # a step that ends more than a period after its sample is a deadline miss
    loop, _ = run_triggered([0.02, 0.04], 0.025, 2)
    assert loop.overruns == 2

"""RealTimeLoop: the one real-time loop of every process (the simulator, the agent, the
ground station and the mocap bridge).

`run(stop, tick)` calls tick() every period_s of wall-clock time, on the loop's own clock:
loop time = wall time since start - slipped_s.

- overrun: a scheduled tick that ended after the next one was due (counted in `overruns`);
- bounded catch-up: when the loop is more than max_lag_s behind its schedule, the missed
  ticks are not run in a burst; the lag is dropped (added to `slipped_s`) and the next tick
  runs at once. A simulator that advances its physics to `loop_time_s()` therefore never
  advances by more than period_s + max_lag_s in one tick.
- waiting: `wait(timeout_s)` (default: stop.wait) may return early, e.g. when a datagram
  arrives; tick() then runs early too and does not count as a scheduled tick.
- tick() returning False ends the loop.

`run_on_trigger(stop, tick, trigger)` is the event-driven form (the agent: a control step per
new own-bearing sample): tick() runs when `trigger` was set, at most at the loop's rate
(ticks at least 0.5 periods apart, and a token bucket with 4 ticks of credit: a sample's
jitter does not hold its step back), and by the timer fallback
when no trigger came within fallback_after_s (1.5 periods) of the previous tick, then every
period while none comes (counted in `timer_ticks`). A tick that ends more than max_lag_s
after its deadline adds the lateness to `slipped_s` (a stall). A tick that
ends more than one period after what released it (the trigger's newest set() since the last
tick: the sample the tick uses; or the fallback's due time) is an overrun.

Both set the process's GIL switch interval to 0.5 ms (hand_the_gil_over_quickly): the
callbacks that feed a loop run on Zenoh's threads and must not wait CPython's default 5 ms
for the loop's thread to let go of the GIL.
"""

from __future__ import annotations

import math
import sys
import threading
import time
from collections.abc import Callable

EARLY_TOLERANCE_S = 1e-6
"""A tick this close to its due time is the scheduled one (clocks are not exact)."""
MIN_STEP_SPACING = 0.5
"""run_on_trigger: a tick starts at least this many periods after the previous one."""
BURST_TICKS = 4.0
"""run_on_trigger's token bucket: at most this many ticks' worth of credit."""
GIL_SWITCH_INTERVAL_S = 5e-4
"""A process that runs a loop asks CPython to hand the GIL over after 0.5 ms (its default:
5 ms), so a Zenoh callback (a command at the simulator, a sensor frame at an agent) waits at
most that long for a busy loop thread (docs/runtime.md, sixth pass)."""


def hand_the_gil_over_quickly() -> None:
    """sys.setswitchinterval(GIL_SWITCH_INTERVAL_S), unless the process asked for less."""
    sys.setswitchinterval(min(sys.getswitchinterval(), GIL_SWITCH_INTERVAL_S))


class Trigger:
    """Set by a data callback; remembers when it was last set (the sample a tick will use)."""

    def __init__(self, clock: Callable[[], float] = time.monotonic) -> None:
        self._clock = clock
        self._event = threading.Event()
        self._lock = threading.Lock()
        self._since: float | None = None
        self.sets = 0

    def set(self) -> None:
        with self._lock:
            self.sets += 1
            self._since = self._clock()
            self._event.set()

    def wait(self, timeout_s: float) -> bool:
        return self._event.wait(timeout_s)

    def take(self) -> float | None:
        """When it was last set since the last take() (None: not set); clears it."""
        with self._lock:
            since, self._since = self._since, None
            self._event.clear()
            return since


class RealTimeLoop:
    def __init__(self, period_s: float, *, max_lag_s: float | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if period_s <= 0:
            raise ValueError(f"period_s must be > 0, got {period_s}")
        self.period_s = period_s
        self.max_lag_s = period_s if max_lag_s is None else max_lag_s
        """Lag tolerated before it is dropped (default: one period)."""
        self.ticks = 0
        """Scheduled ticks run (run_on_trigger: every tick)."""
        self.timer_ticks = 0
        """run_on_trigger: ticks run by the timer fallback (no trigger in time)."""
        self.overruns = 0
        self.slipped_s = 0.0
        self._clock = clock
        self._start: float | None = None

    def loop_time_s(self) -> float:
        """Wall-clock time since run() started, minus what slipped (0 before the start)."""
        if self._start is None:
            return 0.0
        return self._clock() - self._start - self.slipped_s

    def run(self, stop: threading.Event, tick: Callable[[], bool | None],
            wait: Callable[[float], object] | None = None) -> None:
        """tick() at the rate until stop is set (or tick returns False)."""
        wait = wait or stop.wait
        hand_the_gil_over_quickly()
        self._start = self._clock()
        due = 0.0
        while not stop.is_set():
            go_on = tick()
            due = self._account(due)
            if go_on is False:
                return
            wait(max(due - self.loop_time_s(), 0.0))

    def _account(self, due: float) -> float:
        """Counts the tick just run; returns when the next one is due (loop time)."""
        now = self.loop_time_s()
        if now < due - EARLY_TOLERANCE_S:
            return due  # an early tick (the wait returned early): the schedule stands
        self.ticks += 1
        due += self.period_s
        if now > due:
            self.overruns += 1
        if now - due > self.max_lag_s:
            self.slipped_s += now - due
        return due

    def run_on_trigger(self, stop: threading.Event, tick: Callable[[], bool | None],
                       trigger: Trigger, *, min_spacing: float = MIN_STEP_SPACING,
                       burst: float = BURST_TICKS, fallback_after_s: float | None = None,
                       wait: Callable[[float], object] | None = None) -> None:
        """tick() on each trigger, at most at the rate, or by the timer when triggers stop.

        The rate limit has two parts. A tick starts at least `min_spacing` (0.5) periods
        after the previous one, and takes a token from a bucket that gains one per period
        and holds at most `burst` (4). A sample on time, or a little early (jitter), so
        runs at once, whenever the previous step started: a bucket of 1.5, tried before,
        sat empty at a sensor's own rate and held a third of the steps back by the jitter.
        Samples faster than the rate run every 0.5 periods until the bucket is empty, then
        at the rate. `wait(timeout_s)` (default stop.wait) is its sleep."""
        wait = wait or stop.wait
        fallback = 1.5 * self.period_s if fallback_after_s is None else fallback_after_s
        spacing = min_spacing * self.period_s
        hand_the_gil_over_quickly()
        self._start = self._clock()
        last = -math.inf
        after = fallback  # the timer's wait after the last tick: 1.5 periods, then 1 period
        tokens, refilled = 1.0, self._start
        while not stop.is_set():
            now = self._clock()
            due = now + fallback if math.isinf(last) else last + after
            fired = trigger.wait(max(due - now, 0.0))
            now = self._clock()
            tokens, refilled = min(burst, tokens + (now - refilled) / self.period_s), now
            if fired:
                ready_s = max(last + spacing, now + max(1.0 - tokens, 0.0) * self.period_s)
                if ready_s > now:
                    wait(ready_s - now)
                    now = self._clock()
                    tokens, refilled = min(burst, tokens + (now - refilled) / self.period_s), now
            if stop.is_set():
                return
            tokens = max(tokens - 1.0, 0.0)
            released = trigger.take() if fired else None
            last = now
            after = fallback if fired else self.period_s
            go_on = tick()
            self.ticks += 1
            if released is None:  # the timer's: due then, or now if a long tick overran it
                self.timer_ticks += 1
                released = max(due, last)
            late = self._clock() - released - self.period_s
            if late > 0.0:
                self.overruns += 1
            if late > self.max_lag_s:
                self.slipped_s += late  # a stall: the steps it cost are not caught up
            if go_on is False:
                return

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
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

EARLY_TOLERANCE_S = 1e-6
"""A tick this close to its due time is the scheduled one (clocks are not exact)."""


class RealTimeLoop:
    def __init__(self, period_s: float, *, max_lag_s: float | None = None,
                 clock: Callable[[], float] = time.monotonic) -> None:
        if period_s <= 0:
            raise ValueError(f"period_s must be > 0, got {period_s}")
        self.period_s = period_s
        self.max_lag_s = period_s if max_lag_s is None else max_lag_s
        """Lag tolerated before it is dropped (default: one period)."""
        self.ticks = 0
        """Scheduled ticks run."""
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

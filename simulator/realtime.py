"""RealTimeRunner: advance a simulation in wall-clock time and pump its MAVLink endpoint.

One background thread does both, so the physics and the links never run concurrently.
Each iteration waits for a datagram (at most period_s), pumps the endpoint (receive,
commander, commands to the sim, telemetry), then advances the physics to the wall clock.
If the physics falls behind by more than max_step_s, the lag is dropped (counted in
slipped_s) instead of being caught up in one long burst.
"""

from __future__ import annotations

import threading
import time
from typing import Protocol


class Advanceable(Protocol):
    @property
    def time_s(self) -> float: ...
    def advance(self, duration_s: float) -> None: ...


class Pumpable(Protocol):
    def wait(self, timeout_s: float) -> None: ...
    def pump(self, now_s: float | None = None) -> None: ...


class RealTimeRunner:
    def __init__(self, sim: Advanceable, endpoint: Pumpable, *, period_s: float = 0.005,
                 max_step_s: float = 0.05):
        self.sim, self.endpoint = sim, endpoint
        self.period_s, self.max_step_s = period_s, max_step_s
        self.slipped_s = 0.0
        self.error: BaseException | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def start(self) -> RealTimeRunner:
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name="realtime-sim", daemon=True)
        self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
            self._thread = None

    def __enter__(self) -> RealTimeRunner:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def _run(self) -> None:
        wall0, sim0 = time.monotonic(), self.sim.time_s
        try:
            while not self._stop.is_set():
                self.endpoint.wait(self.period_s)
                now = time.monotonic()
                self.endpoint.pump(now)
                due = sim0 + (now - wall0) - self.slipped_s - self.sim.time_s
                if due > self.max_step_s:
                    self.slipped_s += due - self.max_step_s
                    due = self.max_step_s
                if due > 0.0:
                    self.sim.advance(due)
        except BaseException as exc:  # surfaced to tests through .error
            self.error = exc
            raise

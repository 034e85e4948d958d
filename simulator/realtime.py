"""RealTimeRunner: advance a simulation in wall-clock time and pump its MAVLink endpoint.

One background thread runs a transport.realtime.RealTimeLoop, so the physics and the links
never run concurrently. Each iteration waits for a datagram (at most period_s), pumps the
endpoint (receive, commander, commands to the sim, telemetry), then advances the physics to
the loop's time. If the physics falls behind by more than max_step_s, the lag is dropped
(counted in slipped_s) instead of being caught up in one long burst.
"""

from __future__ import annotations

import threading
import time
from typing import Protocol

from transport.realtime import RealTimeLoop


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
        self.loop = RealTimeLoop(period_s, max_lag_s=max_step_s)
        self.error: BaseException | None = None
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._sim0 = 0.0

    @property
    def slipped_s(self) -> float:
        return self.loop.slipped_s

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

    def _tick(self) -> None:
        self.endpoint.pump(time.monotonic())
        due = self._sim0 + self.loop.loop_time_s() - self.sim.time_s
        if due > 0.0:
            self.sim.advance(due)

    def _run(self) -> None:
        self._sim0 = self.sim.time_s
        try:
            self.loop.run(self._stop, self._tick, wait=self.endpoint.wait)
        except BaseException as exc:  # surfaced to tests through .error
            self.error = exc
            raise

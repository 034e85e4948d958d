"""The emergency stop's latency: the ground station's `emergency_stop` -> every vehicle's
braking command.

An agent that takes an emergency stop sends a braking command at once, from the command's
own callback (agent/process.py apply_command), built on no bearing: its VehicleCommand on
sim/<id>/command carries source_bearing_stamp_s == built_stamp_s, which no control step's
command does (those carry the stamp of the bearing they used, older than the build). So the
stop's braking command of vehicle i is the first such command of i built after the stop was
sent, and its latency is when it reached this process (a subscriber of sim/<id>/command,
like the simulator) minus when the stop was sent. On the `zenoh` path that is the command
the simulated vehicle flies; through MAVSDK it is the agent's record of the braking
setpoint (published right after the agent handed it to MAVSDK, not its arrival at PX4).
"""

from __future__ import annotations

import threading
import time
from collections.abc import Sequence

from protocol import keys
from protocol import messages as m
from transport.bus import Bus, Subscription


class BrakingWatch:
    """Records, per vehicle, when its bearing-free (braking) commands arrive."""

    def __init__(self, bus: Bus) -> None:
        self._lock = threading.Lock()
        self._arrivals: dict[int, list[tuple[float, float]]] = {}
        """agent id -> (built_stamp_s, arrival time here) of its bearing-free commands."""
        self._sub: Subscription = bus.subscribe(keys.expr(bus.swarm, keys.Kind.SIM_COMMAND),
                                                m.VehicleCommand, self._on_command)

    def _on_command(self, msg: m.VehicleCommand, _key: str) -> None:
        if msg.source_bearing_stamp_s != msg.built_stamp_s:
            return
        now = time.time()
        with self._lock:
            self._arrivals.setdefault(msg.agent_id, []).append((msg.built_stamp_s, now))

    def latencies_s(self, sent_s: float, ids: Sequence[int]) -> dict[int, float | None]:
        """Per vehicle: its first braking command built at or after sent_s, arrival minus
        sent_s (s); None if none arrived."""
        with self._lock:
            out: dict[int, float | None] = {}
            for i in ids:
                after = [arrived for built, arrived in self._arrivals.get(i, [])
                         if built >= sent_s]
                out[i] = min(after) - sent_s if after else None
            return out

    def wait(self, sent_s: float, ids: Sequence[int], timeout_s: float
             ) -> dict[int, float | None]:
        """latencies_s once every vehicle has one (or after timeout_s)."""
        deadline = time.monotonic() + timeout_s
        while True:
            got = self.latencies_s(sent_s, ids)
            if all(v is not None for v in got.values()) or time.monotonic() > deadline:
                return got
            time.sleep(0.01)

    def close(self) -> None:
        self._sub.undeclare()


def measure_estop(bus: Bus, ids: Sequence[int], timeout_s: float = 3.0
                  ) -> dict[int, float | None]:
    """Send one `emergency_stop` to all on gs/command (as the ground station does) and
    return each vehicle's latency to its braking command (s; None: none within timeout_s)."""
    watch = BrakingWatch(bus)
    try:
        time.sleep(0.3)  # the subscription reaches the peers before the stop is sent
        operator = bus.publisher(keys.gs_command(bus.swarm), m.Command)
        sent_s = time.time()
        operator.put(command="emergency_stop", target="all")
        return watch.wait(sent_s, ids, timeout_s)
    finally:
        watch.close()

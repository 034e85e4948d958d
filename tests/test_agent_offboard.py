"""The agent sees its vehicle leave offboard (issue #13, item 2).

A real AgentProcess (rigidity controller, its real 50 Hz loop) flies the real MAVSDK backend
against the simulator's PX4-compatible MAVLink endpoint; its status goes out on a real Zenoh
session and is read back by a subscriber. The control loop is stalled (a callback holding the
agent's lock) long enough to trip the backend's watchdog; then the status must say what the
vehicle does (PX4 HOLD, not 'flying'), and the agent must resume offboard once its loop runs
again. A pilot's mode switch, instead, is reported and left alone. A vehicle that crashes is
reported landed (PX4 disarms it), never flying.
"""

from __future__ import annotations

import threading
import time
import uuid
from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np
import pytest

from agent.core import AgentCore, AgentCoreConfig
from agent.messages_io import reference_from_message
from agent.process import AgentLoopConfig, AgentProcess
from formation.spec import load_formation, resolve_formation
from formation.types import ThrustRates
from protocol import keys
from protocol import messages as m
from simulator.px4_modes import LandedState, Px4Mode, Result
from tests.conftest import free_port
from tests.test_mavlink import PARAMS, Rig, rig, wait_for  # noqa: F401 - rig is a fixture
from transport.session import open_bus

pytestmark = pytest.mark.serial

SPEC = load_formation(resolve_formation("fig4-3"))
AGENT = SPEC.ids[0]


@dataclass
class Flight:
    rig: Rig
    process: AgentProcess
    statuses: list[m.AgentStatus]

    def last(self) -> m.AgentStatus:
        assert self.statuses, "no status received"
        return self.statuses[-1]

    def wait_status(self, predicate, timeout_s: float) -> m.AgentStatus:
        wait_for(lambda: bool(self.statuses) and predicate(self.statuses[-1]), timeout_s)
        return self.statuses[-1]

    def statuses_since(self, t0: float) -> list[m.AgentStatus]:
        return [s for s in list(self.statuses) if s.stamp_s >= t0]


def formation_ref() -> m.FormationRef:
    return m.FormationRef(version=1, name=SPEC.name, ids=tuple(SPEC.ids),
                          edges=tuple((int(i), int(j)) for i, j in SPEC.edge_ids()),
                          desired_bearings=SPEC.desired_bearings(),
                          desired_positions=SPEC.positions, scale=1.0,
                          sender="gs", seq=0, stamp_s=time.time())


@pytest.fixture
def flight(rig: Rig) -> Iterator[Flight]:  # noqa: F811 - the fixture imported above
    bus = open_bus(f"t-{uuid.uuid4().hex[:8]}", f"agent/{AGENT}",
                   connect=[f"tcp/127.0.0.1:{free_port()}"])
    statuses: list[m.AgentStatus] = []
    bus.subscribe(keys.agent_status(bus.swarm, AGENT), m.AgentStatus,
                  lambda msg, _key: statuses.append(msg))
    vehicle = rig.vehicle(watchdog_s=0.3)
    vehicle.start(timeout_s=40.0)
    core = AgentCore(AGENT, PARAMS, AgentCoreConfig(controller="rigidity"))
    process = AgentProcess(core, bus, vehicle, AgentLoopConfig(autostart=True, status_hz=25.0))
    reference = reference_from_message(formation_ref())
    process._on_formation(formation_ref(), "gs/formation")
    targets = reference.out_neighbours(AGENT)
    desired = np.array([reference.desired_bearings[(AGENT, j)] for j in targets])
    stop = threading.Event()

    def feed_bearings() -> None:  # the formation is already right: the agent hovers
        while not stop.wait(1 / 30):
            with process._lock:
                core.on_own_bearings(targets, desired, time.time())

    threads = [threading.Thread(target=feed_bearings, daemon=True),
               threading.Thread(target=process.run, args=(stop,), daemon=True)]
    for thread in threads:
        thread.start()
    try:
        yield Flight(rig, process, statuses)
    finally:
        stop.set()
        for thread in threads:
            thread.join(10.0)
        vehicle.shutdown()
        bus.close()


def flying(status: m.AgentStatus) -> bool:
    return status.mode == "flying" and status.offboard and status.vehicle_mode == "offboard"


def test_stalled_loop_trips_the_watchdog_is_reported_and_offboard_resumes(flight: Flight):
    flight.wait_status(flying, 10.0)
    z0 = flight.rig.sim.positions_world[0, 2]
    with flight.process._lock:  # a stalled control loop: no send() for 0.8 s
        time.sleep(0.8)
        assert flight.rig.endpoint.mode(0) is Px4Mode.HOLD  # the watchdog handed over
    released = time.time()
    held = flight.wait_status(lambda s: not s.offboard, 2.0)
    assert held.mode == "hold" and held.vehicle_mode == "hold"
    assert held.offboard_exit == "watchdog" and held.watchdog_trips == 1
    assert held.solver_status == "not_offboard"  # the step's hold reason (agent/modes.py)
    back = flight.wait_status(lambda s: flying(s) and s.offboard_resumes == 1, 6.0)
    assert back.watchdog_trips == 1 and back.offboard_exit == ""
    assert back.deadline_misses >= 1 and back.loop_slipped_s > 0.5  # the 0.8 s stall, dropped
    assert flight.rig.endpoint.mode(0) is Px4Mode.OFFBOARD
    out_of_offboard = [s for s in flight.statuses_since(released) if not s.offboard]
    assert out_of_offboard and all(s.mode != "flying" for s in out_of_offboard)
    time.sleep(1.0)  # and it keeps flying: offboard, in the air, near where it was
    assert flying(flight.last()) and flight.rig.endpoint.mode(0) is Px4Mode.OFFBOARD
    assert abs(flight.rig.sim.positions_world[0, 2] - z0) < 0.5
    assert flight.last().vehicle_sends > 0


def test_a_pilot_taking_over_is_reported_and_left_alone(flight: Flight):
    flight.wait_status(flying, 10.0)
    endpoint = flight.rig.endpoint
    with endpoint._lock:  # the pilot's RC mode switch to position control
        endpoint.logic(0).request_mode(Px4Mode.POSCTL, time.monotonic())
    taken = flight.wait_status(lambda s: not s.offboard, 3.0)
    assert taken.mode == "manual" and taken.vehicle_mode == "posctl"
    assert taken.offboard_exit == "autopilot" and taken.solver_status == "not_offboard"
    time.sleep(2.0)  # the agent does not take the vehicle back
    assert endpoint.mode(0) is Px4Mode.POSCTL
    last = flight.last()
    assert last.mode == "manual" and last.offboard_resumes == 0 and not last.offboard


def test_a_crashed_vehicle_is_landed_disarmed_and_never_reported_flying(flight: Flight):
    """The agent's own send path commands minimum thrust (a controller gone wrong) while its
    loop is held: the vehicle falls from its take-off height and crashes in the simulator.
    The simulated PX4 then reports it on the ground and disarmed, as PX4 does, and the agent's
    status says 'landed' from then on, never 'flying'."""
    flight.wait_status(flying, 10.0)
    sim, endpoint, process = flight.rig.sim, flight.rig.endpoint, flight.process
    with process._lock:  # the loop waits; this thread sends instead, at 50 Hz
        deadline = time.monotonic() + 5.0
        while not sim.crashed()[0]:
            assert time.monotonic() < deadline, "the vehicle did not crash"
            process._send(ThrustRates(0.0, np.zeros(3)), time.time(), 0.0)
            time.sleep(0.02)
        logic = endpoint.logic(0)
        wait_for(lambda: not process.vehicle.status().armed, 3.0)  # MAVSDK saw the HEARTBEAT
        assert not logic.armed and logic.landed_state is LandedState.ON_GROUND
    released = time.time()
    down = flight.wait_status(lambda s: s.stamp_s >= released, 3.0)
    assert down.mode == "landed", down
    assert down.clamped > 0  # the agent's one clamp raised the 0 N to thrust_min_n
    time.sleep(1.0)  # it stays down: PX4 refuses to arm it, the agent does not resume it
    after = flight.statuses_since(released)
    assert after and all(s.mode == "landed" for s in after), {s.mode for s in after}
    assert flight.last().offboard_resumes == 0 and not endpoint.logic(0).armed
    with endpoint._lock:
        assert endpoint.logic(0).request_arm(True, time.monotonic()) is Result.DENIED

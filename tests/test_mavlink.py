"""The simulator's PX4-compatible MAVLink endpoint against the real MAVSDK backend.

Real mavsdk library, real UDP on 127.0.0.1 (free ports), real SimulatedSwarm physics advanced
in real time by RealTimeRunner. Timing bounds are generous: 2 shared cores.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import textwrap
import threading
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass

import numpy as np
import pytest
from pymavlink.dialects.v20 import common as mavlink

from agent.vehicle import CommandStamp, OffboardExit, Vehicle, VehicleError
from agent.vehicle_mavsdk import MavsdkConfig, MavsdkVehicle
from formation.frames import flu_to_frd
from formation.types import ThrustRates
from formation.vehicle import VehicleParams
from simulator.mavlink_endpoint import EndpointConfig, MavlinkEndpoint
from simulator.modes import Px4Mode
from simulator.realtime import RealTimeRunner
from simulator.world import SimulatedSwarm
from tests.conftest import REPO

pytestmark = pytest.mark.serial

PARAMS = VehicleParams()


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclass
class Rig:
    sim: SimulatedSwarm
    endpoint: MavlinkEndpoint
    runner: RealTimeRunner
    url: str

    def vehicle(self, **config) -> MavsdkVehicle:
        return MavsdkVehicle(PARAMS, MavsdkConfig(url=self.url, takeoff_height_m=1.5, **config))


@pytest.fixture
def rig() -> Iterator[Rig]:
    sim = SimulatedSwarm(PARAMS, 1, noise=False)
    sim.reset_hover(np.zeros((1, 3)), np.zeros(1))  # on the ground
    remote, local = free_udp_port(), free_udp_port()
    endpoint = MavlinkEndpoint(sim, PARAMS, 1, EndpointConfig(remote_ports=(remote,),
                                                              local_ports=(local,)))
    runner = RealTimeRunner(sim, endpoint).start()
    yield Rig(sim, endpoint, runner, f"udpin://127.0.0.1:{remote}")
    runner.stop()
    endpoint.close()
    assert runner.error is None


def stamp() -> CommandStamp:
    return CommandStamp(0, time.time(), 0.0)


def wait_for(predicate: Callable[[], bool], timeout_s: float) -> float:
    """Seconds until predicate() holds; fails after timeout_s."""
    start = time.monotonic()
    while not predicate():
        assert time.monotonic() - start < timeout_s, f"not within {timeout_s} s"
        time.sleep(0.01)
    return time.monotonic() - start


def record_modes(vehicle: MavsdkVehicle, stop: threading.Event) -> list[str]:
    seen: list[str] = []

    def sample() -> None:
        while not stop.is_set():
            if not seen or seen[-1] != vehicle.mode:
                seen.append(vehicle.mode)
            time.sleep(0.01)
    threading.Thread(target=sample, daemon=True).start()
    return seen


def test_flight_arm_takeoff_offboard_rates_round_trip_land_disarm(rig: Rig):
    vehicle = rig.vehicle()
    assert isinstance(vehicle, Vehicle)
    stop = threading.Event()
    modes = record_modes(vehicle, stop)
    vehicle.start(timeout_s=40.0)
    assert rig.endpoint.mode(0) is Px4Mode.OFFBOARD and rig.endpoint.armed(0)
    assert vehicle.mode == "offboard" and vehicle.armed and vehicle.link_ok
    assert rig.sim.positions_world[0, 2] > 1.0
    time.sleep(0.05)  # let the sampler see the last mode
    compact = [m for m in modes if m in ("takeoff", "hold", "offboard")]
    assert compact[-3:] == ["takeoff", "hold", "offboard"], modes

    received: list[tuple[float, np.ndarray, float]] = []
    rig.endpoint.add_setpoint_listener(
        lambda i, sp: received.append((sp.received_s, sp.rates_frd_rad_s, sp.thrust_normalized)))
    yaw0 = float(rig.sim.yaws_rad[0])
    command = ThrustRates(PARAMS.weight_n * 1.02, np.array([0.05, -0.04, 0.4]))
    latencies = []
    for _ in range(100):  # 2 s at 50 Hz
        sent = time.monotonic()
        vehicle.send(command, stamp())
        time.sleep(0.02)
        if received:
            latencies.append(received[-1][0] - sent)
    state = vehicle.state()
    assert state is not None
    _, rates_frd, thrust = received[-1]
    assert np.allclose(rates_frd, flu_to_frd(command.rates_body_rad_s), atol=1e-6)
    assert thrust == pytest.approx(vehicle.thrust_model.normalized(command.thrust_n), abs=1e-6)
    assert thrust == pytest.approx(1.02 * PARAMS.hover_thrust_normalized, abs=1e-6)
    assert len(received) >= 80  # our 50 Hz (plus MAVSDK's 20 Hz re-sends)
    yaw_turned = float(np.angle(np.exp(1j * (rig.sim.yaws_rad[0] - yaw0))))
    assert 0.4 < yaw_turned < 1.2  # +z FLU = counter-clockwise: the ENU yaw grows (0.8 rad)
    assert np.allclose(state.rates_body_rad_s, rig.sim.rates_body[0], atol=0.05)
    assert np.allclose(state.velocity_world_m_s, rig.sim.velocities_world[0], atol=0.1)
    assert np.median(latencies) < 0.02

    vehicle.autopilot_hold()
    wait_for(lambda: vehicle.mode == "hold" and rig.endpoint.mode(0) is Px4Mode.HOLD, 5.0)
    vehicle.land()
    wait_for(lambda: vehicle.mode == "land", 5.0)
    vehicle.shutdown()  # waits for the touchdown, disarms
    stop.set()
    assert not rig.endpoint.armed(0)
    assert rig.sim.positions_world[0, 2] < 0.05
    assert not rig.sim.crashed()[0]


def test_frozen_control_loop_trips_watchdog_to_hold(rig: Rig):
    vehicle = rig.vehicle(watchdog_s=0.3)
    vehicle.start(timeout_s=40.0)
    for _ in range(25):
        vehicle.send(ThrustRates(PARAMS.weight_n, np.zeros(3)), stamp())
        time.sleep(0.02)
    frozen_at = time.monotonic()
    wait_for(lambda: rig.endpoint.mode(0) is Px4Mode.HOLD, 3.0)
    assert time.monotonic() - frozen_at < 0.3 + 0.5
    assert not rig.endpoint.in_failsafe(0)  # handed over to HOLD, not an offboard loss
    wait_for(lambda: vehicle.mode == "hold", 2.0)
    status = vehicle.status()
    assert status.watchdog_trips == 1 and not status.offboard
    assert status.offboard_exit is OffboardExit.WATCHDOG
    vehicle.shutdown()


def test_start_is_cancelled_during_take_off_and_shutdown_lands(rig: Rig):
    """SIGTERM during start-up: start() ends within a step, shutdown() lands and disarms."""
    vehicle = rig.vehicle()
    cancel = threading.Event()
    errors: list[Exception] = []

    def start() -> None:
        try:
            vehicle.start(timeout_s=40.0, cancel=cancel)
        except VehicleError as exc:
            errors.append(exc)

    starter = threading.Thread(target=start, daemon=True)
    starter.start()
    wait_for(lambda: rig.endpoint.mode(0) is Px4Mode.TAKEOFF, 30.0)
    cancel.set()
    cancelled_at = time.monotonic()
    starter.join(5.0)
    assert not starter.is_alive() and time.monotonic() - cancelled_at < 1.0
    assert errors and "stopped" in str(errors[0])
    vehicle.shutdown()
    assert not rig.endpoint.armed(0) and rig.sim.positions_world[0, 2] < 0.05


def test_vehicle_loss_is_reported_within_3_5_s_and_recovers(rig: Rig):
    vehicle = rig.vehicle()
    vehicle.start(timeout_s=40.0)
    vehicle.autopilot_hold()
    rig.endpoint.close()
    assert wait_for(lambda: not vehicle.link_ok, 3.5) < 3.5
    time.sleep(0.5)
    rig.endpoint.open()
    wait_for(lambda: vehicle.link_ok and vehicle.mode == "hold", 10.0)
    assert vehicle.status().link_losses == 1
    vehicle.shutdown()


AGENT_SCRIPT = textwrap.dedent("""
    import sys, time
    import numpy as np
    from agent.vehicle import CommandStamp
    from agent.vehicle_mavsdk import MavsdkConfig, MavsdkVehicle
    from formation.types import ThrustRates
    from formation.vehicle import VehicleParams
    params = VehicleParams()
    vehicle = MavsdkVehicle(params, MavsdkConfig(url=sys.argv[1], takeoff_height_m=1.5))
    vehicle.start(timeout_s=40.0)
    print("OFFBOARD", flush=True)
    while True:
        vehicle.send(ThrustRates(params.weight_n, np.zeros(3)), CommandStamp(0, time.time(), 0.0))
        time.sleep(0.02)
""")


def test_killed_agent_process_fails_over_to_hold(rig: Rig):
    agent = subprocess.Popen([sys.executable, "-c", AGENT_SCRIPT, rig.url], cwd=REPO,
                             stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True,
                             env={**os.environ, "PYTHONPATH": str(REPO)})
    try:
        assert agent.stdout is not None and agent.stdout.readline().strip() == "OFFBOARD"
        time.sleep(0.5)
        assert rig.endpoint.mode(0) is Px4Mode.OFFBOARD
        agent.send_signal(signal.SIGKILL)
        killed_at = time.monotonic()
        wait_for(lambda: rig.endpoint.mode(0) is Px4Mode.HOLD, 5.0)
        loss_t = rig.endpoint.logic(0).params["COM_OF_LOSS_T"]
        assert time.monotonic() - killed_at < loss_t + 0.2
        assert rig.endpoint.in_failsafe(0)
        z0, t0 = rig.sim.positions_world[0, 2], rig.sim.time_s
        wait_for(lambda: rig.sim.time_s > t0 + 1.0, 10.0)  # 1 s of simulated time, however loaded
        assert rig.sim.positions_world[0, 2] < z0 - 0.2  # the failsafe descends
    finally:
        agent.kill()
        agent.wait()


class RawGcs:
    """A bare pymavlink client for the parts MAVSDK hides (rejections, parameters)."""

    def __init__(self, rig: Rig, sysid: int = 1):
        self.port = int(rig.url.rsplit(":", 1)[1])
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)
        self.sock.bind(("127.0.0.1", self.port))
        self.sock.settimeout(0.2)
        self.mav = mavlink.MAVLink(None, srcSystem=1, srcComponent=195)
        self.target = sysid
        self.remote = ("127.0.0.1", rig.endpoint.local_port(0))

    def send(self, msg: mavlink.MAVLink_message) -> None:
        self.sock.sendto(msg.pack(self.mav), self.remote)

    def drain(self) -> None:
        """Drop the telemetry queued while this client was not reading: a full receive
        buffer drops the next datagram, which may be the ACK (a CI run lost one so)."""
        self.sock.setblocking(False)
        try:
            while True:
                self.sock.recv(65536)
        except BlockingIOError:
            pass
        finally:
            self.sock.settimeout(0.2)

    def command(self, cmd: int, *params: float, target: int | None = None) -> int:
        p = list(params) + [0.0] * (7 - len(params))
        self.drain()   # nothing queued before the command can be its ACK
        self.send(self.mav.command_long_encode(target or self.target, 1, cmd, 0, *p))
        reply = self.wait_for("COMMAND_ACK", lambda m: m.command == cmd, ACK_TIMEOUT_S)
        return -1 if reply is None else reply.result

    def wait_for(self, kind: str, accept: Callable, timeout_s: float):
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            try:
                data = self.sock.recv(65536)
            except TimeoutError:
                continue
            for msg in self.mav.parse_buffer(data) or []:
                if msg.get_type() == kind and accept(msg):
                    return msg
        return None


ACK_TIMEOUT_S = 3.0
"""Generous: this client parses the 50 Hz telemetry in Python on a loaded 2-core machine (an
ACK took over 1 s once in a full-suite run)."""


def test_endpoint_speaks_px4_to_a_raw_client(rig: Rig):
    gcs = RawGcs(rig)
    beat = gcs.wait_for("HEARTBEAT", lambda m: True, 2.0)
    assert beat.autopilot == mavlink.MAV_AUTOPILOT_PX4 and beat.type == mavlink.MAV_TYPE_QUADROTOR
    assert beat.custom_mode == Px4Mode.HOLD.custom_mode == (4 << 16 | 3 << 24)
    rejected = mavlink.MAV_RESULT_TEMPORARILY_REJECTED
    assert gcs.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 6, 0) == rejected  # no setpoint stream
    assert gcs.command(mavlink.MAV_CMD_DO_REPOSITION) == mavlink.MAV_RESULT_UNSUPPORTED
    assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1, target=2) == -1  # not ours
    gcs.send(gcs.mav.param_request_read_encode(1, 1, b"COM_OF_LOSS_T", -1))
    value = gcs.wait_for("PARAM_VALUE", lambda m: m.param_id == "COM_OF_LOSS_T", 1.0)
    assert value is not None and value.param_value == pytest.approx(1.0)
    gcs.send(gcs.mav.param_set_encode(1, 1, b"COM_OF_LOSS_T", 0.5,
                                      mavlink.MAV_PARAM_TYPE_REAL32))
    assert gcs.wait_for("PARAM_VALUE", lambda m: m.param_value == pytest.approx(0.5), 1.0)
    assert rig.endpoint.logic(0).params["COM_OF_LOSS_T"] == pytest.approx(0.5)
    assert gcs.command(mavlink.MAV_CMD_COMPONENT_ARM_DISARM, 1) == mavlink.MAV_RESULT_ACCEPTED
    assert gcs.wait_for("HEARTBEAT", lambda m: m.base_mode & mavlink.MAV_MODE_FLAG_SAFETY_ARMED,
                        1.0)
    for _ in range(60):  # 1.2 s of setpoints, then OFFBOARD is accepted
        gcs.send(gcs.mav.set_attitude_target_encode(0, 1, 1, 128, [1, 0, 0, 0], 0, 0, 0, 0.3))
        time.sleep(0.02)
    assert gcs.command(mavlink.MAV_CMD_DO_SET_MODE, 1, 6, 0) == mavlink.MAV_RESULT_ACCEPTED
    assert rig.endpoint.mode(0) is Px4Mode.OFFBOARD
    setpoint = rig.endpoint.last_setpoint(0)
    assert setpoint is not None and setpoint.thrust_normalized == pytest.approx(0.3)
    gcs.sock.close()


def test_px4_logic_a_crash_lands_and_disarms_in_any_mode() -> None:
    """PX4's land detector and commander on a crash: on the ground and disarmed at once, even
    in offboard with setpoints streaming; arming is refused afterwards."""
    from simulator.px4_modes import LandedState, Px4ModeLogic, RateSetpoint, Result

    logic = Px4ModeLogic()
    up, still = np.array([0.0, 0.0, 2.0]), np.zeros(3)
    assert logic.request_arm(True, 0.0) is Result.ACCEPTED
    logic.step(0.0, up, still, 0.0)
    for k in range(60):  # a 1.2 s stream of setpoints, then offboard
        logic.on_setpoint(RateSetpoint(received_s=k * 0.02, thrust_normalized=0.5,
                                       rates_frd_rad_s=np.zeros(3)))
    assert logic.request_mode(Px4Mode.OFFBOARD, 1.19) is Result.ACCEPTED
    assert isinstance(logic.step(1.19, up, still, 0.0), RateSetpoint)
    in_air = logic.landed_state
    logic.changed = False
    logic.step(1.2, np.array([0.0, 0.0, 0.0]), np.array([0.0, 0.0, -5.0]), 0.0, crashed=True)
    assert (in_air, logic.landed_state) == (LandedState.IN_AIR, LandedState.ON_GROUND)
    assert not logic.armed and logic.mode is Px4Mode.HOLD and logic.changed
    assert logic.request_arm(True, 1.3) is Result.DENIED

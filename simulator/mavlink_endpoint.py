"""A PX4-compatible MAVLink 2 endpoint (UDP) per simulated vehicle; one object serves n.

Vehicle i is system i + 1 (component 1). Like PX4 SITL it sends from local_base_port + i
(default 14580 + i) to remote_base_port + i (default 14540 + i) on host (127.0.0.1).
pump() runs on one thread (simulator/realtime.py), which also advances the physics. Mode logic:
simulator/px4_modes.py; commands: px4_commands.py; messages: mavlink_telemetry.py.
"""

from __future__ import annotations

import logging
import math
import select
import socket
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Protocol

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from formation.frames import frd_to_flu
from formation.quaternion import yaw_from_quaternion
from formation.types import ThrustRates, VehicleState, VelocityYawRate
from formation.vehicle import VehicleParams
from simulator import mavlink_telemetry as tm
from simulator.modes import Px4Mode
from simulator.px4_commands import handle_command, rate_setpoint
from simulator.px4_modes import (
    DEFAULT_PARAMS,
    FailsafeHold,
    Idle,
    Px4ModeLogic,
    RateSetpoint,
    VelocityWorld,
)


class VehicleSimulation(Protocol):
    """The part of simulator.world.SimulatedSwarm the endpoint uses."""

    @property
    def positions_world(self) -> np.ndarray: ...
    @property
    def velocities_world(self) -> np.ndarray: ...
    @property
    def quaternions(self) -> np.ndarray: ...
    def command_thrust_rates(self, index: int, command: ThrustRates) -> None: ...
    def command_velocity_yaw_rate(self, index: int, command: VelocityYawRate) -> None: ...
    def command_failsafe_hold(self, index: int) -> None: ...
    def sensed_state(self, index: int) -> VehicleState: ...
    def crashed(self) -> np.ndarray:
        """Per vehicle: it has crashed (bool array)."""
        ...


@dataclass(frozen=True)
class EndpointConfig:
    host: str = "127.0.0.1"
    """Where the agents listen (PX4 SITL's -t target address)."""
    hosts: tuple[str, ...] | None = None
    """Explicit agent address per vehicle (overrides host), e.g. one companion computer each."""
    bind_host: str | None = None
    """Where the vehicles' sockets bind (default: host; 0.0.0.0 when agents are elsewhere)."""
    remote_base_port: int = 14540
    """Vehicle i sends to host:remote_base_port + i (where the agent's udpin listens)."""
    local_base_port: int = 14580
    """Vehicle i sends from (and listens on) local_base_port + i."""
    remote_ports: tuple[int, ...] | None = None
    """Explicit remote port per vehicle (overrides remote_base_port)."""
    local_ports: tuple[int, ...] | None = None
    telemetry_hz: float = 50.0
    status_hz: float = 1.0
    home: tm.Home = tm.Home()

    def ports(self, index: int) -> tuple[int, int]:
        local = self.local_ports[index] if self.local_ports else self.local_base_port + index
        remote = self.remote_ports[index] if self.remote_ports else self.remote_base_port + index
        return local, remote

    def remote_host(self, index: int) -> str:
        return self.hosts[index] if self.hosts else self.host


SetpointListener = Callable[[int, RateSetpoint], None]
_log = logging.getLogger(__name__)


class _Link:
    """One vehicle: its socket, MAVLink codec, commander and battery."""

    def __init__(self, index: int, px4_params: dict[str, float]):
        self.index, self.sysid = index, index + 1
        self.mav = mavlink.MAVLink(None, srcSystem=self.sysid, srcComponent=1)
        self.mav.robust_parsing = True
        self.logic = Px4ModeLogic(px4_params)
        self.battery = tm.Battery()
        self.sock: socket.socket | None = None
        self.remote: tuple[str, int] = ("127.0.0.1", 0)
        self.next_fast_s = self.next_slow_s = 0.0
        self.applied: type | None = None


class MavlinkEndpoint:
    def __init__(self, sim: VehicleSimulation, params: VehicleParams, n: int,
                 config: EndpointConfig | None = None,
                 px4_params: dict[str, float] | None = None):
        self.sim, self.params, self.n = sim, params, n
        self.config = config or EndpointConfig()
        defaults = dict(DEFAULT_PARAMS, MPC_THR_HOVER=params.hover_thrust_normalized)
        defaults.update(px4_params or {})
        self._links = [_Link(i, dict(defaults)) for i in range(n)]
        self._listeners: list[SetpointListener] = []
        self._lock = threading.RLock()
        self._boot_s = time.monotonic()
        self._last_pump_s: float | None = None
        self.open()

    # -- life cycle ------------------------------------------------------------------------
    def open(self) -> None:
        """Bind the vehicles' sockets (again, after close(): the vehicles come back)."""
        with self._lock:
            for link in self._links:
                if link.sock is not None:
                    continue
                local, remote = self.config.ports(link.index)
                sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
                sock.bind((self.config.bind_host or self.config.remote_host(link.index), local))
                sock.setblocking(False)
                link.sock, link.remote = sock, (self.config.remote_host(link.index), remote)
                link.next_fast_s = link.next_slow_s = 0.0

    def close(self) -> None:
        """Close the sockets: the vehicles fall silent (their physics and logic go on)."""
        with self._lock:
            for link in self._links:
                if link.sock is not None:
                    link.sock.close()
                    link.sock = None

    @property
    def is_open(self) -> bool:
        return any(link.sock is not None for link in self._links)

    # -- what tests and reports read -------------------------------------------------------
    def mode(self, index: int) -> Px4Mode:
        return self._links[index].logic.mode

    def armed(self, index: int) -> bool:
        return self._links[index].logic.armed

    def in_failsafe(self, index: int) -> bool:
        return self._links[index].logic.failsafe

    def last_setpoint(self, index: int) -> RateSetpoint | None:
        """Rates (FRD), thrust (0..1) and time.monotonic() receipt time of the last one."""
        return self._links[index].logic.last_setpoint

    def logic(self, index: int) -> Px4ModeLogic:
        """The vehicle's commander (its .params are the PX4 parameters)."""
        return self._links[index].logic

    def local_port(self, index: int) -> int:
        return self.config.ports(index)[0]

    def add_setpoint_listener(self, listener: SetpointListener) -> None:
        """listener(index, setpoint) runs on the pump thread right after each receipt."""
        self._listeners.append(listener)

    def wait(self, timeout_s: float) -> None:
        """Block until a datagram arrives or timeout_s passes."""
        socks = [link.sock for link in self._links if link.sock is not None]
        try:
            if socks:
                select.select(socks, [], [], timeout_s)
                return
        except (OSError, ValueError):
            pass
        time.sleep(timeout_s)

    def pump(self, now_s: float | None = None) -> None:
        """Receive and handle messages, run each commander, command the sim, send telemetry."""
        now_s = time.monotonic() if now_s is None else now_s
        with self._lock:
            dt_s = 0.0 if self._last_pump_s is None else now_s - self._last_pump_s
            self._last_pump_s = now_s
            positions, velocities = self.sim.positions_world, self.sim.velocities_world
            yaws = yaw_from_quaternion(self.sim.quaternions)
            crashed = self.sim.crashed()
            for link in self._links:
                self._receive(link, now_s)
                self._control(link, now_s, positions[link.index], velocities[link.index],
                              float(np.atleast_1d(yaws)[link.index]), bool(crashed[link.index]))
                link.battery.drain(dt_s, armed=link.logic.armed, flying=not link.logic.landed)
                self._telemetry(link, now_s, positions[link.index], velocities[link.index])

    def _control(self, link: _Link, now_s: float, position: np.ndarray, velocity: np.ndarray,
                 yaw_rad: float, crashed: bool = False) -> None:
        was_crashed = link.logic.crashed
        command = link.logic.step(now_s, position, velocity, yaw_rad, crashed=crashed)
        if link.logic.crashed and not was_crashed:
            _log.warning("vehicle %d crashed: on the ground, disarmed", link.index)
        if link.logic.changed:
            self._heartbeat(link)
        i = link.index
        if isinstance(command, RateSetpoint):
            thrust_n = command.thrust_normalized * self.params.rotor_thrust_peak_n
            self.sim.command_thrust_rates(i, ThrustRates(thrust_n,
                                                         frd_to_flu(command.rates_frd_rad_s)))
        elif isinstance(command, VelocityWorld):
            c, s = math.cos(yaw_rad), math.sin(yaw_rad)
            vx, vy, vz = command.velocity_world_m_s
            v_yaw = np.array([c * vx + s * vy, -s * vx + c * vy, vz])
            self.sim.command_velocity_yaw_rate(i, VelocityYawRate(v_yaw, command.yaw_rate_rad_s))
        elif isinstance(command, FailsafeHold):
            if link.applied is not FailsafeHold:
                _log.warning("vehicle %d: offboard setpoints lost, failsafe (HOLD, descend)", i)
                self.sim.command_failsafe_hold(i)
        elif isinstance(command, Idle):
            self.sim.command_thrust_rates(i, ThrustRates(0.0, np.zeros(3)))
        link.applied = type(command)

    def _send(self, link: _Link, msg: mavlink.MAVLink_message) -> None:
        if link.sock is None:
            return
        try:
            link.sock.sendto(msg.pack(link.mav), link.remote)
        except OSError:
            pass  # nobody listening yet: like UDP to a closed port, nothing to do

    def _heartbeat(self, link: _Link) -> None:
        link.logic.changed = False
        self._send(link, tm.heartbeat(link.mav, link.logic))

    def _telemetry(self, link: _Link, now_s: float, position: np.ndarray,
                   velocity: np.ndarray) -> None:
        if link.sock is None:
            return
        boot_ms = int((now_s - self._boot_s) * 1000) & 0xFFFFFFFF
        if now_s >= link.next_slow_s:
            link.next_slow_s = max(link.next_slow_s + 1.0 / self.config.status_hz, now_s)
            self._heartbeat(link)
            for msg in tm.status_messages(link.mav, link.battery, link.logic.landed_state):
                self._send(link, msg)
        if now_s >= link.next_fast_s:
            link.next_fast_s = max(link.next_fast_s + 1.0 / self.config.telemetry_hz, now_s)
            sensed = self.sim.sensed_state(link.index)
            for msg in tm.fast_messages(link.mav, boot_ms, position, sensed):
                self._send(link, msg)
            self._send(link, tm.global_position(link.mav, boot_ms, self.config.home,
                                                position, velocity, sensed.quaternion))

    # -- receiving -------------------------------------------------------------------------
    def _receive(self, link: _Link, now_s: float) -> None:
        while link.sock is not None:
            try:
                data, _ = link.sock.recvfrom(65536)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                return  # e.g. ICMP port unreachable from an earlier send
            try:
                messages = link.mav.parse_buffer(data) or []
            except mavlink.MAVError:
                continue
            for msg in messages:
                try:
                    self._handle(link, msg, now_s)
                except Exception:  # one bad message must not stop the vehicle
                    _log.exception("vehicle %d: failed to handle %s", link.index, msg)

    def _handle(self, link: _Link, msg: mavlink.MAVLink_message, now_s: float) -> None:
        kind = msg.get_type()
        target = getattr(msg, "target_system", link.sysid)
        if target not in (0, link.sysid):
            return
        if kind in ("COMMAND_LONG", "COMMAND_INT"):
            self._command(link, msg, now_s)
        elif kind == "SET_ATTITUDE_TARGET":
            self._attitude_target(link, msg, now_s)
        elif kind.startswith("PARAM_"):
            for reply in tm.param_replies(link.mav, link.logic.params, msg):
                self._send(link, reply)
        elif kind == "SET_MODE":
            main, sub = (msg.custom_mode >> 16) & 0xFF, (msg.custom_mode >> 24) & 0xFF
            mode = Px4Mode.from_main_sub(main, sub)
            if mode is not None:
                link.logic.request_mode(mode, now_s)
        elif kind == "PING" and msg.target_system == 0:
            self._send(link, link.mav.ping_encode(msg.time_usec, msg.seq,
                                                  msg.get_srcSystem(), msg.get_srcComponent()))
        elif kind == "TIMESYNC" and msg.tc1 == 0:
            self._send(link, link.mav.timesync_encode(time.monotonic_ns(), msg.ts1))
        if link.logic.changed:
            self._heartbeat(link)

    def _attitude_target(self, link: _Link, msg: mavlink.MAVLink_message, now_s: float) -> None:
        setpoint = rate_setpoint(msg, now_s)
        if setpoint is None:
            return
        link.logic.on_setpoint(setpoint)
        for listener in self._listeners:
            listener(link.index, setpoint)

    def _command(self, link: _Link, msg: mavlink.MAVLink_message, now_s: float) -> None:
        result, reply = handle_command(link.mav, msg, link.logic, now_s, sysid=link.sysid,
                                       home=self.config.home, battery=link.battery)
        self._send(link, link.mav.command_ack_encode(msg.command, int(result), 0, 0,
                                                     msg.get_srcSystem(),
                                                     msg.get_srcComponent()))
        if reply is not None:
            self._send(link, reply)

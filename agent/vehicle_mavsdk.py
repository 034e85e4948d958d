"""The mavsdk vehicle backend: PX4 (SITL, real, or the simulator's endpoint) over MAVSDK 4.

The agent's ENU/FLU commands and states cross to PX4's NED/FRD through formation/frames.py
only. Thrust newtons -> PX4's 0..1 thrust is agent/thrust_model.py. Offboard setpoints are
SET_ATTITUDE_TARGET body rates + thrust (Offboard.set_attitude_rate).

Watchdog: MAVSDK re-sends the last setpoint at 20 Hz forever, so a stalled control loop
would never trip PX4's offboard-loss failsafe. A thread here checks that send() was called
within watchdog_s; if not it sends a level hover setpoint (zero rates, hover thrust) and
stops offboard, which puts PX4 in HOLD (status().offboard_exit WATCHDOG). After that, send()
no longer reaches the vehicle's controller until resume_offboard(), which the agent calls once
its loop runs again and PX4 is still in HOLD. The same thread sees PX4 leave offboard by
itself (a pilot's mode switch, a failsafe: offboard_exit AUTOPILOT) and counts telemetry link
losses.

Offboard loss: when this process or its link dies, PX4 keeps flying the last body-rate
setpoint, open loop, until COM_OF_LOSS_T has passed (PX4's default 1 s). A rate and a thrust
that were right for one 20 ms control step, held for 1 s, tilt the vehicle by tens of degrees
and drop it: from 1 m it hits the ground before (or just after) the failsafe starts. start()
therefore sets COM_OF_LOSS_T to offboard_loss_timeout_s (0.3 s, like the watchdog).
"""

from __future__ import annotations

import logging
import math
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from mavsdk import ComponentType, Configuration, Mavsdk
from mavsdk.plugins.action import Action, ActionError
from mavsdk.plugins.offboard import AttitudeRate, Offboard, OffboardError
from mavsdk.plugins.param import Param, ParamError
from mavsdk.plugins.telemetry import LandedState, Telemetry

from agent.thrust_model import ThrustModel
from agent.vehicle import CommandStamp, OffboardExit, VehicleError, VehicleStatus
from agent.vehicle_mavsdk_telemetry import TelemetryCache
from formation.cache import private_native_tmpdir
from formation.frames import flu_to_frd
from formation.types import ThrustRates, VehicleState
from formation.vehicle import VehicleParams

log = logging.getLogger(__name__)
_REARM_S = 2.0
"""Arm again when no HEARTBEAT reported armed this long after an accepted arm (PX4: 1 Hz)."""


def default_url(index: int, host: str = "0.0.0.0", base_port: int = 14540) -> str:
    """PX4 SITL instance i talks to the companion computer on UDP base_port + i."""
    return f"udpin://{host}:{base_port + index}"


@dataclass(frozen=True)
class MavsdkConfig:
    url: str = "udpin://0.0.0.0:14540"
    """MAVSDK connection URL: udpin://HOST:PORT (SITL), serial:///dev/ttyUSB0:921600 (radio)."""
    takeoff_height_m: float = 2.0
    accept_flying: bool = True
    """An armed vehicle already in the air is taken over as is (no arm, no takeoff)."""
    watchdog_s: float = 0.3
    offboard_loss_timeout_s: float | None = 0.3
    """Written to PX4's COM_OF_LOSS_T at start (None: leave PX4's value). It bounds how long
    PX4 flies the last rate setpoint after this process or its link died; MAVSDK re-sends the
    setpoint every 50 ms while the process lives, so it is only reached by a real loss."""
    link_timeout_s: float = 0.5
    """Telemetry older than this means the link is down."""
    connect_timeout_s: float = 20.0
    step_timeout_s: float = 10.0
    """Telemetry, parameter, arm and offboard steps."""
    takeoff_timeout_s: float = 30.0
    land_timeout_s: float = 30.0
    """shutdown(): LAND until touchdown (PX4 descends at MPC_LAND_SPEED, 0.7 m/s: 20 m in
    under 30 s; the demo's arena is 14 m high)."""
    disarm_timeout_s: float = 3.0
    hover_stream_s: float = 1.2
    """Hover setpoints streamed before offboard (PX4 wants > 1 s)."""


class MavsdkVehicle:
    """agent.vehicle.Vehicle over MAVSDK. One instance (and one UDP port) per vehicle."""

    commands_on_bus = False

    def __init__(self, params: VehicleParams, config: MavsdkConfig | None = None) -> None:
        self.params, self.config = params, config or MavsdkConfig()
        self.thrust_model = ThrustModel.from_params(params)
        self._mavsdk: Mavsdk | None = None
        self._telemetry = TelemetryCache(self.config.link_timeout_s)
        self._cmd_lock = threading.Lock()
        self._stop = threading.Event()
        self._watchdog: threading.Thread | None = None
        self._transition = threading.Lock()
        """Held while offboard is entered or left (the watchdog thread and the agent's)."""
        self._offboard_active = False
        self._exit = OffboardExit.NONE
        self._last_send_s = 0.0
        self._streaming_since_s = 0.0
        self._counts = dict(sends=0, watchdog_trips=0, link_losses=0, offboard_resumes=0)
        self._cancel = threading.Event()

    # -- start-up: the story of a flight, one step per line ---------------------------------
    def start(self, timeout_s: float = 60.0, cancel: threading.Event | None = None) -> None:
        """Connect, arm, take off and enter offboard; the vehicle then hovers on send().
        `cancel` set (SIGTERM) ends it between and within steps with a VehicleError."""
        self._cancel = cancel or threading.Event()
        deadline = time.monotonic() + timeout_s
        self._connect(self._budget(deadline, self.config.connect_timeout_s))
        self._wait_for_telemetry(self._budget(deadline, self.config.step_timeout_s))
        self._read_hover_thrust(self._budget(deadline, self.config.step_timeout_s))
        self._set_offboard_loss_timeout()
        if self._already_flying():
            log.info("vehicle already flying: taking it over without arming or takeoff")
        else:
            self._arm_and_take_off(deadline)
        self._stream_hover(self.config.hover_stream_s)
        self._start_offboard(self._budget(deadline, self.config.step_timeout_s))

    def _connect(self, timeout_s: float) -> None:
        private_native_tmpdir()  # MAVSDK's temporary folders: removed when this process exits
        config = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
        self._mavsdk = Mavsdk(config)
        result = self._mavsdk.add_any_connection(self.config.url)
        if int(result) != 0:
            raise VehicleError(f"connect: cannot open {self.config.url}: {result!r}")
        system = self._first_autopilot(timeout_s)
        if system is None:
            raise VehicleError(f"connect: no autopilot on {self.config.url} "
                               f"within {timeout_s:.1f} s")
        self._telemetry_plugin = Telemetry(system)
        self._action, self._offboard, self._param = Action(system), Offboard(system), \
            Param(system)
        self._telemetry.subscribe(self._telemetry_plugin)
        self._stop.clear()
        self._watchdog = threading.Thread(target=self._watch, name="mavsdk-watchdog",
                                          daemon=True)
        self._watchdog.start()

    def _first_autopilot(self, timeout_s: float) -> object | None:
        """MAVSDK's first_autopilot, in 0.5 s slices so that a cancel is seen."""
        assert self._mavsdk is not None
        end = time.monotonic() + timeout_s
        while True:
            system = self._mavsdk.first_autopilot(min(0.5, max(end - time.monotonic(), 0.0)))
            if system is not None or time.monotonic() >= end:
                return system
            self._check_cancel()

    def _wait_for_telemetry(self, timeout_s: float) -> None:
        self._wait(lambda: self._telemetry.state() is not None and self._telemetry.link_ok(),
                   timeout_s, "telemetry: no attitude, rates and velocity")

    def _read_hover_thrust(self, timeout_s: float) -> None:
        try:
            thr_hover = self._param.get_param_float("MPC_THR_HOVER")
        except ParamError as exc:
            raise VehicleError(f"parameters: cannot read MPC_THR_HOVER: {exc}") from None
        self.thrust_model = ThrustModel.from_params(self.params, thr_hover)
        log.info("MPC_THR_HOVER %.3f: max thrust %.2f N", thr_hover,
                 self.thrust_model.max_thrust_n)

    def _set_offboard_loss_timeout(self) -> None:
        value = self.config.offboard_loss_timeout_s
        if value is None:
            return
        try:
            self._param.set_param_float("COM_OF_LOSS_T", value)
        except ParamError as exc:
            raise VehicleError(f"parameters: cannot set COM_OF_LOSS_T: {exc}") from None
        log.info("COM_OF_LOSS_T %.2f s", value)

    def _already_flying(self) -> bool:
        t = self._telemetry
        return self.config.accept_flying and t.armed and t.landed_state == LandedState.IN_AIR

    def _arm(self, timeout_s: float) -> None:
        """Arm; again every 2 s until a HEARTBEAT reports armed (see _arm_and_take_off)."""
        end = time.monotonic() + timeout_s
        while True:
            _action("arm", self._action.arm)
            wait_s = min(_REARM_S, end - time.monotonic())
            if self._holds_within(lambda: self._telemetry.armed, wait_s):
                return
            if time.monotonic() >= end:
                raise VehicleError(f"arm: not reported armed within {timeout_s:.1f} s")
            log.warning("arm accepted but not reported armed: arming again")

    def _arm_and_take_off(self, deadline: float) -> None:
        """Arm and take off; once more if PX4 disarmed in between. A vehicle found armed on
        the ground in a failsafe (the previous agent died) is auto-disarmed COM_DISARM_LAND
        after touchdown: an arm just before that is accepted as a no-op (already armed), and
        the vehicle is disarmed right after it, or before the take-off."""
        for attempt in (1, 2):
            self._arm(self._budget(deadline, self.config.step_timeout_s))
            try:
                self._take_off(self._budget(deadline, self.config.takeoff_timeout_s))
                return
            except VehicleError:
                if attempt == 2 or not self._holds_within(lambda: not self._telemetry.armed,
                                                          1.0):
                    raise
                log.warning("disarmed by PX4 during take-off (auto-disarm after a landing): "
                            "arming again")

    def _take_off(self, timeout_s: float) -> None:
        height_m = self.config.takeoff_height_m
        _action("takeoff", lambda: self._action.set_takeoff_altitude(height_m))
        _action("takeoff", self._action.takeoff)
        # PX4 climbs to the take-off altitude above home (the local origin), also when the
        # vehicle is already in the air (e.g. descending in a failsafe).
        self._wait(lambda: not self._telemetry.armed
                   or (self._telemetry.up_m >= height_m - 0.3
                       and self._telemetry.landed_state == LandedState.IN_AIR),
                   timeout_s, f"takeoff: {height_m:.1f} m not reached")
        if not self._telemetry.armed:
            raise VehicleError("takeoff: disarmed before reaching the height")

    def _stream_hover(self, duration_s: float) -> None:
        end = time.monotonic() + duration_s
        while time.monotonic() < end:
            self._set_rate(self._hover_rate())
            time.sleep(0.02)

    def _start_offboard(self, timeout_s: float) -> None:
        try:
            self._offboard.start()
        except OffboardError as exc:
            raise VehicleError(f"offboard: PX4 refused to start offboard: {exc}") from None
        self._wait(lambda: self._telemetry.mode == "offboard", timeout_s,
                   "offboard: mode not reported")
        self._last_send_s = time.monotonic()
        self._offboard_active, self._exit = True, OffboardExit.NONE

    def resume_offboard(self, timeout_s: float = 5.0) -> None:
        """Back to offboard after autopilot_hold() or a watchdog trip. PX4 wants setpoints
        streamed first: the control loop's own send() calls when it is running, otherwise
        hover setpoints streamed here."""
        with self._transition:
            if self._offboard_active:
                return
            if self._loop_streaming():
                _wait_until(lambda: time.monotonic() - self._streaming_since_s
                            >= self.config.hover_stream_s, timeout_s,
                            "resume: control loop not streaming setpoints")
            else:
                self._stream_hover(self.config.hover_stream_s)
            self._start_offboard(timeout_s)
            self._counts["offboard_resumes"] += 1
        log.info("back in offboard")

    def _loop_streaming(self) -> bool:
        return time.monotonic() - self._last_send_s < self.config.watchdog_s

    # -- the control loop ------------------------------------------------------------------
    def state(self) -> VehicleState | None:
        return self._telemetry.state()

    def send(self, command: ThrustRates, stamp: CommandStamp) -> int:
        """One offboard setpoint. The command is finite and within the bounds: the agent's
        agent.command.CommandGate, the one clamp, ran just before; this only converts it.
        Returns the lower bound of the time_boot_ms MAVSDK stamps it with (its clock is
        CLOCK_MONOTONIC in ms, time.monotonic()'s)."""
        now = time.monotonic()
        if not self._loop_streaming():
            self._streaming_since_s = now
        self._counts["sends"] += 1
        self._last_send_s = now
        rate = self._attitude_rate(command)
        sent_ms = int(time.monotonic() * 1e3) % 2**32
        self._set_rate(rate)
        return sent_ms

    def _attitude_rate(self, command: ThrustRates) -> AttitudeRate:
        """FLU rad/s -> FRD deg/s, N -> PX4's normalised thrust (ThrustModel)."""
        rates_frd = flu_to_frd(np.asarray(command.rates_body_rad_s, float))
        roll, pitch, yaw = (math.degrees(float(r)) for r in rates_frd)
        return AttitudeRate(roll, pitch, yaw, self.thrust_model.normalized(command.thrust_n))

    def _hover_rate(self) -> AttitudeRate:
        return AttitudeRate(0.0, 0.0, 0.0, self.thrust_model.thr_hover)

    def _set_rate(self, rate: AttitudeRate) -> None:
        with self._cmd_lock:
            try:
                self._offboard.set_attitude_rate(rate)
            except OffboardError as exc:
                log.debug("set_attitude_rate failed: %s", exc)

    # -- handing back to the autopilot -----------------------------------------------------
    def autopilot_hold(self) -> None:
        """PX4 HOLD: stop offboard (PX4 falls back to HOLD), or command HOLD if that fails."""
        with self._transition:
            self._leave_offboard(OffboardExit.AUTOPILOT_HOLD)
            try:
                self._offboard.stop()
            except OffboardError:
                _action("hold", self._action.hold)

    def land(self) -> None:
        with self._transition:
            self._leave_offboard(OffboardExit.LAND)
            _action("land", self._action.land)

    def _leave_offboard(self, why: OffboardExit) -> None:
        self._offboard_active, self._exit = False, why

    def shutdown(self) -> None:
        """Land and disarm (or hold if landing fails), then release MAVSDK."""
        if self._mavsdk is None:
            return
        try:
            self._land_and_disarm()
        except VehicleError as exc:
            log.error("%s; leaving the vehicle in HOLD", exc)
            try:
                self.autopilot_hold()
            except VehicleError:
                pass
        finally:
            self._release()

    def _land_and_disarm(self) -> None:
        """LAND also on the ground (offboard there still spins the motors), then disarm."""
        t = self._telemetry
        log.info("shutdown: armed %s, %s, mode %s", t.armed, t.landed_state.name, t.mode)
        if not t.armed:
            return
        self.land()
        _wait_until(lambda: t.landed_state == LandedState.ON_GROUND or not t.armed,
                    self.config.land_timeout_s, "shutdown: not landed")
        log.info("shutdown: landed")
        self._disarm(self.config.disarm_timeout_s)
        log.info("shutdown: disarmed")

    def _disarm(self, timeout_s: float) -> None:
        """Disarm; PX4 refuses until its own land detector agrees (and may disarm first)."""
        end = time.monotonic() + timeout_s
        while self._telemetry.armed:
            try:
                _action("disarm", self._action.disarm)
                return
            except VehicleError:
                if time.monotonic() > end:
                    raise
                time.sleep(0.3)

    def _release(self) -> None:
        self._stop.set()
        if self._watchdog is not None:
            self._watchdog.join(timeout=2.0)
        assert self._mavsdk is not None
        self._mavsdk.destroy()
        self._mavsdk = None

    # -- status ----------------------------------------------------------------------------
    @property
    def link_ok(self) -> bool:
        return self._telemetry.link_ok()

    @property
    def mode(self) -> str:
        return self._telemetry.mode

    @property
    def armed(self) -> bool:
        return self._telemetry.armed

    def status(self) -> VehicleStatus:
        return VehicleStatus(link_ok=self.link_ok, mode=self.mode, armed=self.armed,
                             offboard=self._offboard_active, offboard_exit=self._exit,
                             **self._counts)

    def _watch(self) -> None:
        was_ok = True
        while not self._stop.wait(0.05):
            ok = self._telemetry.link_ok()
            if was_ok and not ok:
                self._counts["link_losses"] += 1
                log.warning("telemetry link lost")
            was_ok = ok
            if self._offboard_active and self._transition.acquire(blocking=False):
                try:
                    self._check_offboard()
                finally:
                    self._transition.release()

    def _check_offboard(self) -> None:
        """(Watchdog thread, transition lock held.) Trip on a stalled loop; notice PX4
        leaving offboard by itself."""
        if not self._offboard_active:
            return
        stale_s = time.monotonic() - self._last_send_s
        if stale_s > self.config.watchdog_s:
            self._trip(stale_s)
        elif self._telemetry.link_ok() and self._telemetry.mode != "offboard":
            log.warning("PX4 left offboard by itself (now %s)", self._telemetry.mode)
            self._leave_offboard(OffboardExit.AUTOPILOT)

    def _trip(self, stale_s: float) -> None:
        log.warning("no command for %.2f s: hover, then HOLD", stale_s)
        self._leave_offboard(OffboardExit.WATCHDOG)
        self._counts["watchdog_trips"] += 1
        self._set_rate(self._hover_rate())
        try:
            self._offboard.stop()
        except OffboardError as exc:
            log.error("watchdog: offboard stop failed: %s", exc)

    def _wait(self, predicate: Callable[[], bool], timeout_s: float, what: str) -> None:
        """_wait_until, ended early (VehicleError) when start() is cancelled."""
        _wait_until(lambda: predicate() or self._cancel.is_set(), timeout_s, what)
        self._check_cancel()

    def _holds_within(self, predicate: Callable[[], bool], timeout_s: float) -> bool:
        held = _holds_within(lambda: predicate() or self._cancel.is_set(), timeout_s)
        self._check_cancel()
        return held

    def _check_cancel(self) -> None:
        if self._cancel.is_set():
            raise VehicleError("start: stopped (SIGTERM or Ctrl-C)")

    def _budget(self, deadline: float, step_s: float) -> float:
        self._check_cancel()
        remaining = deadline - time.monotonic()
        if remaining <= 0.0:
            raise VehicleError("start: overall timeout exceeded")
        return min(step_s, remaining)


def _action(step: str, call: Callable[[], object]) -> None:
    try:
        call()
    except ActionError as exc:
        raise VehicleError(f"{step}: {exc}") from None


def _wait_until(predicate: Callable[[], bool], timeout_s: float, what: str) -> None:
    end = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() > end:
            raise VehicleError(f"{what} within {timeout_s:.1f} s")
        time.sleep(0.02)


def _holds_within(predicate: Callable[[], bool], timeout_s: float) -> bool:
    """Whether predicate() becomes true within timeout_s (e.g. a HEARTBEAT after an ACK)."""
    try:
        _wait_until(predicate, timeout_s, "")
    except VehicleError:
        return False
    return True

"""A PX4-like per-vehicle mode logic (arming, offboard, failsafe, takeoff).

PX4 encodes its mode (simulator/modes.py Px4Mode) in HEARTBEAT.custom_mode as
``main << 16 | sub << 24``. The logic below is the part of PX4's commander that a companion
computer sees: it accepts or refuses arm and mode requests, checks the offboard setpoint
stream, fails over to HOLD when the stream stops for COM_OF_LOSS_T, and runs a simple position
controller for TAKEOFF, HOLD and LAND.

Landing and crashes, as PX4's land detector and commander report them: a vehicle low and
still is landed (EXTENDED_SYS_STATE ON_GROUND) and, after a LAND or a failsafe descent, is
disarmed COM_DISARM_LAND later. A crashed vehicle (simulator/world.py `crashed()`: it hit the
ground too fast, or its state blew up) is landed at once, whatever its mode, and is disarmed
at once (PX4's failure detector terminates the flight; the land detector then reports it on
the ground); it refuses to arm again. So no companion computer sees a crashed vehicle armed
in the air, still flying offboard.

All positions here are world ENU (the simulator's frame); MAVLink frames are handled by the
endpoint through formation/frames.py.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

import numpy as np

from formation.quaternion import wrap_angle
from simulator.modes import SUPPORTED_MODES, Px4Mode


class LandedState(enum.IntEnum):
    """MAV_LANDED_STATE."""

    UNDEFINED = 0
    ON_GROUND = 1
    IN_AIR = 2
    TAKEOFF = 3
    LANDING = 4


class Result(enum.IntEnum):
    """MAV_RESULT."""

    ACCEPTED = 0
    TEMPORARILY_REJECTED = 1
    DENIED = 2
    UNSUPPORTED = 3
    FAILED = 4


@dataclass(frozen=True)
class RateSetpoint:
    """A SET_ATTITUDE_TARGET body-rate setpoint as PX4 received it."""

    rates_frd_rad_s: np.ndarray = field(repr=False)
    thrust_normalized: float
    received_s: float
    """time.monotonic() at receipt."""
    time_boot_ms: int = 0
    """The message's time_boot_ms (MAVSDK: the sender's CLOCK_MONOTONIC, ms)."""


@dataclass(frozen=True)
class FailsafeHold:
    """Command: the simulator's own failsafe (level, descend slowly, land)."""


@dataclass(frozen=True)
class Idle:
    """Command: motors at idle (disarmed)."""


@dataclass(frozen=True)
class VelocityWorld:
    """Command: world ENU velocity (m/s) and yaw rate (rad/s, ENU) for the velocity loop."""

    velocity_world_m_s: np.ndarray = field(repr=False)
    yaw_rate_rad_s: float


DEFAULT_PARAMS: dict[str, float] = {
    "MPC_THR_HOVER": 0.5,    # hover thrust (0..1); the endpoint sets the vehicle's value
    "COM_OF_LOSS_T": 1.0,    # s without offboard setpoint before the failsafe
    "MIS_TAKEOFF_ALT": 2.5,  # m, takeoff height when NAV_TAKEOFF carries none
    "MPC_TKO_SPEED": 1.5,    # m/s climb speed in TAKEOFF
    "MPC_LAND_SPEED": 0.7,   # m/s descent speed in LAND
    "MPC_XY_VEL_MAX": 2.0,   # m/s horizontal speed limit of the position controller
    "COM_DISARM_LAND": 2.0,  # s on the ground before the automatic disarm
}

OFFBOARD_STREAM_S = 1.0
"""Setpoints must have been streamed for this long before OFFBOARD is accepted."""
_STREAM_GAP_S = 0.5
_POSITION_GAIN_1_S = 1.0
_YAW_GAIN_1_S = 1.0
_LANDED_HEIGHT_M = 0.15
_LANDED_SPEED_M_S = 0.3


class Px4ModeLogic:
    """One vehicle's commander: modes, arming, offboard checks, failsafe, position control."""

    def __init__(self, params: dict[str, float] | None = None, *, ground_z_m: float = 0.0):
        self.params = dict(DEFAULT_PARAMS if params is None else params)
        self.ground_z_m = ground_z_m
        self.mode = Px4Mode.HOLD
        self.armed = False
        self.failsafe = False
        self.landed = True
        self.crashed = False
        """The vehicle has crashed (the simulator says so; it never un-crashes)."""
        self.last_setpoint: RateSetpoint | None = None
        self.changed = False
        """Set on every arm or mode change (the endpoint sends a HEARTBEAT and clears it)."""
        self._stream_start_s: float | None = None
        self._target_world = np.zeros(3)
        self._target_yaw_rad = 0.0
        self._landed_since_s: float | None = None
        self._position = np.zeros(3)
        self._yaw_rad = 0.0

    # -- requests from the ground control / companion computer ----------------------------
    def request_arm(self, arm: bool, now_s: float, *, force: bool = False) -> Result:
        if arm == self.armed:
            return Result.ACCEPTED
        if not arm and not self.landed and not force:
            return Result.DENIED
        if arm and ((not self.landed and not force) or self.crashed):
            return Result.DENIED
        self.armed = arm
        self.failsafe = False
        if arm:
            self._hold_here()
        self.changed = True
        return Result.ACCEPTED

    def request_mode(self, mode: Px4Mode, now_s: float) -> Result:
        if mode not in SUPPORTED_MODES:
            return Result.UNSUPPORTED
        if mode is Px4Mode.OFFBOARD and not self.offboard_signal_ok(now_s):
            return Result.TEMPORARILY_REJECTED
        if mode is Px4Mode.TAKEOFF:
            return self.request_takeoff(None, now_s)
        self._enter(mode)
        return Result.ACCEPTED

    def request_takeoff(self, height_m: float | None, now_s: float) -> Result:
        if not self.armed:
            return Result.DENIED
        if height_m is None or not math.isfinite(height_m) or height_m <= 0.0:
            height_m = self.params["MIS_TAKEOFF_ALT"]
        self._enter(Px4Mode.TAKEOFF)
        self._target_world = np.array([*self._position[:2], self.ground_z_m + height_m])
        return Result.ACCEPTED

    def on_setpoint(self, setpoint: RateSetpoint) -> None:
        last = self.last_setpoint
        if last is None or setpoint.received_s - last.received_s > _STREAM_GAP_S:
            self._stream_start_s = setpoint.received_s
        self.last_setpoint = setpoint

    def offboard_signal_ok(self, now_s: float) -> bool:
        last = self.last_setpoint
        return (last is not None and self._stream_start_s is not None
                and now_s - last.received_s < _STREAM_GAP_S
                and now_s - self._stream_start_s >= OFFBOARD_STREAM_S)

    # -- the control step ------------------------------------------------------------------
    def step(self, now_s: float, position_world: np.ndarray, velocity_world: np.ndarray,
             yaw_rad: float, *, crashed: bool = False,
             ) -> RateSetpoint | FailsafeHold | Idle | VelocityWorld:
        """Update the mode logic with the vehicle's state; return what to command. `crashed`:
        the simulator's verdict on this vehicle (landed and disarmed at once, see above)."""
        self._position = np.asarray(position_world, float)
        self._yaw_rad = float(yaw_rad)
        height_m = self._position[2] - self.ground_z_m
        self.crashed = self.crashed or bool(crashed)
        self.landed = self.crashed or bool(height_m < _LANDED_HEIGHT_M
                                           and np.linalg.norm(velocity_world)
                                           < _LANDED_SPEED_M_S)
        if self.crashed and self.armed:
            self._disarm()
        if not self.armed:
            self._landed_since_s = None
            return Idle()
        self._auto_disarm(now_s)
        if self.mode is Px4Mode.OFFBOARD:
            last = self.last_setpoint
            if last is None or now_s - last.received_s > self.params["COM_OF_LOSS_T"]:
                self._enter(Px4Mode.HOLD)
                self.failsafe = True
            else:
                return last
        if self.failsafe:
            return FailsafeHold()
        if self.landed and self.mode is not Px4Mode.TAKEOFF:
            return Idle()
        if self.mode is Px4Mode.TAKEOFF and abs(self._target_world[2] - self._position[2]) < 0.2:
            self._enter(Px4Mode.HOLD, keep_target=True)
        if self.mode is Px4Mode.LAND:
            velocity = self._position_velocity()
            velocity[2] = -self.params["MPC_LAND_SPEED"]
        else:
            velocity = self._position_velocity()
        yaw_rate = _YAW_GAIN_1_S * float(wrap_angle(self._target_yaw_rad - self._yaw_rad))
        return VelocityWorld(velocity, yaw_rate)

    @property
    def landed_state(self) -> LandedState:
        if self.landed:
            return LandedState.ON_GROUND
        if self.mode is Px4Mode.TAKEOFF:
            return LandedState.TAKEOFF
        if self.mode is Px4Mode.LAND or self.failsafe:
            return LandedState.LANDING
        return LandedState.IN_AIR

    # -- internals -------------------------------------------------------------------------
    def _enter(self, mode: Px4Mode, *, keep_target: bool = False) -> None:
        if mode is not Px4Mode.OFFBOARD and not keep_target:
            self._hold_here()
        self.failsafe = False
        if mode is not self.mode:
            self.changed = True
        self.mode = mode

    def _hold_here(self) -> None:
        self._target_world = self._position.copy()
        self._target_yaw_rad = self._yaw_rad

    def _position_velocity(self) -> np.ndarray:
        velocity = _POSITION_GAIN_1_S * (self._target_world - self._position)
        xy_max = self.params["MPC_XY_VEL_MAX"]
        xy_norm = float(np.linalg.norm(velocity[:2]))
        if xy_norm > xy_max:
            velocity[:2] *= xy_max / xy_norm
        climb = self.params["MPC_TKO_SPEED"]
        velocity[2] = float(np.clip(velocity[2], -self.params["MPC_LAND_SPEED"], climb))
        return velocity

    def _auto_disarm(self, now_s: float) -> None:
        descending = self.mode is Px4Mode.LAND or self.failsafe
        if not (self.landed and descending):
            self._landed_since_s = None
            return
        if self._landed_since_s is None:
            self._landed_since_s = now_s
        elif now_s - self._landed_since_s >= self.params["COM_DISARM_LAND"]:
            self._disarm()

    def _disarm(self) -> None:
        """The commander's own disarm (after a landing, or a crash): HOLD, disarmed."""
        self.armed = False
        self.failsafe = False
        self.mode = Px4Mode.HOLD
        self.changed = True
        self._landed_since_s = None

"""The MAVLink messages a PX4 vehicle sends, built from the simulator's ENU/FLU state.

Frame conversion goes through formation/frames.py only. Message contents follow PX4:
ATTITUDE_QUATERNION (NED/FRD attitude, FRD body rates), LOCAL_POSITION_NED, ODOMETRY
(frame LOCAL_NED, child frame BODY_FRD: the velocity is in the body FRD frame), HIGHRES_IMU
(FRD specific force and gyro), SYS_STATUS (battery), EXTENDED_SYS_STATE (landed state);
and the replies of the PARAM protocol (every parameter is a float, MAV_PARAM_TYPE_REAL32).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pymavlink.dialects.v20 import common as mavlink

from formation.frames import enu_to_ned, flu_to_frd, quat_enu_flu_to_ned_frd, yaw_enu_to_ned
from formation.quaternion import quat_to_rotation, yaw_from_quaternion
from formation.types import VehicleState
from simulator.px4_modes import Px4ModeLogic

PX4_VERSION = (1 << 24) | (15 << 16) | (0 << 8) | mavlink.FIRMWARE_VERSION_TYPE_OFFICIAL
"""AUTOPILOT_VERSION.flight_sw_version: PX4 v1.15.0, official."""
CAPABILITIES = (mavlink.MAV_PROTOCOL_CAPABILITY_MAVLINK2
                | mavlink.MAV_PROTOCOL_CAPABILITY_COMMAND_INT
                | mavlink.MAV_PROTOCOL_CAPABILITY_PARAM_ENCODE_BYTEWISE
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_ATTITUDE_TARGET
                | mavlink.MAV_PROTOCOL_CAPABILITY_SET_POSITION_TARGET_LOCAL_NED)
_SENSORS = (mavlink.MAV_SYS_STATUS_SENSOR_3D_GYRO | mavlink.MAV_SYS_STATUS_SENSOR_3D_ACCEL
            | mavlink.MAV_SYS_STATUS_SENSOR_ANGULAR_RATE_CONTROL
            | mavlink.MAV_SYS_STATUS_SENSOR_ATTITUDE_STABILIZATION
            | mavlink.MAV_SYS_STATUS_SENSOR_BATTERY)
_NAN21 = [math.nan] * 21
_EARTH_RADIUS_M = 6_371_000.0


@dataclass
class Battery:
    """A simple drain model: constant current by flight phase, voltage linear in charge."""

    capacity_mah: float = 5000.0
    cells: int = 4
    remaining: float = 1.0
    current_a: float = 0.0

    def drain(self, dt_s: float, *, armed: bool, flying: bool) -> None:
        self.current_a = 15.0 if flying else (3.0 if armed else 0.3)
        used_mah = self.current_a * dt_s * 1000.0 / 3600.0
        self.remaining = max(0.0, self.remaining - used_mah / self.capacity_mah)

    @property
    def voltage_v(self) -> float:
        return self.cells * (3.5 + 0.7 * self.remaining) - 0.01 * self.current_a


@dataclass(frozen=True)
class Home:
    """Home (the local origin) on the globe; PX4 SITL's default near Zurich."""

    lat_deg: float = 47.397742
    lon_deg: float = 8.545594
    alt_m: float = 488.0


def heartbeat(mav: mavlink.MAVLink, logic: Px4ModeLogic) -> mavlink.MAVLink_message:
    """PX4's HEARTBEAT: custom mode main << 16 | sub << 24, SAFETY_ARMED when armed."""
    base = mavlink.MAV_MODE_FLAG_CUSTOM_MODE_ENABLED
    if logic.armed:
        base |= mavlink.MAV_MODE_FLAG_SAFETY_ARMED
    state = (mavlink.MAV_STATE_CRITICAL if logic.failsafe else
             mavlink.MAV_STATE_ACTIVE if logic.armed else mavlink.MAV_STATE_STANDBY)
    return mav.heartbeat_encode(mavlink.MAV_TYPE_QUADROTOR, mavlink.MAV_AUTOPILOT_PX4, base,
                                logic.mode.custom_mode, state)


def fast_messages(mav: mavlink.MAVLink, boot_ms: int, position_world: np.ndarray,
                  sensed: VehicleState) -> list[mavlink.MAVLink_message]:
    """The 50 Hz set, from the true position and the noisy onboard estimate."""
    time_us = boot_ms * 1000
    q_ned_frd = quat_enu_flu_to_ned_frd(sensed.quaternion)
    rates_frd = flu_to_frd(sensed.rates_body_rad_s)
    p_ned = enu_to_ned(position_world)
    v_ned = enu_to_ned(sensed.velocity_world_m_s)
    v_body_frd = flu_to_frd(quat_to_rotation(sensed.quaternion).T @ sensed.velocity_world_m_s)
    accel_frd = flu_to_frd(sensed.accel_body_m_s2)
    q = [float(c) for c in q_ned_frd]
    r = [float(c) for c in rates_frd]
    return [
        mav.attitude_quaternion_encode(boot_ms, *q, *r),
        mav.local_position_ned_encode(boot_ms, *map(float, p_ned), *map(float, v_ned)),
        mav.odometry_encode(time_us, mavlink.MAV_FRAME_LOCAL_NED, mavlink.MAV_FRAME_BODY_FRD,
                            *map(float, p_ned), q, *map(float, v_body_frd), *r,
                            _NAN21, _NAN21, 0, mavlink.MAV_ESTIMATOR_TYPE_VIO, 100),
        mav.highres_imu_encode(time_us, *map(float, accel_frd), *r, 0.2, 0.0, 0.4,
                               1013.25, 0.0, float(position_world[2]), 25.0, 0x1FFF),
    ]


def status_messages(mav: mavlink.MAVLink, battery: Battery,
                    landed_state: int) -> list[mavlink.MAVLink_message]:
    """The 1 Hz set."""
    return [
        mav.sys_status_encode(_SENSORS, _SENSORS, _SENSORS, 100,
                              int(battery.voltage_v * 1000), int(battery.current_a * 100),
                              int(round(battery.remaining * 100)), 0, 0, 0, 0, 0, 0),
        mav.extended_sys_state_encode(mavlink.MAV_VTOL_STATE_UNDEFINED, int(landed_state)),
    ]


def autopilot_version(mav: mavlink.MAVLink, sysid: int) -> mavlink.MAVLink_message:
    zeros8 = [0] * 8
    return mav.autopilot_version_encode(CAPABILITIES, PX4_VERSION, 0, 0, 0, zeros8, zeros8,
                                        zeros8, 0, 0, sysid)


def home_position(mav: mavlink.MAVLink, home: Home) -> mavlink.MAVLink_message:
    return mav.home_position_encode(int(home.lat_deg * 1e7), int(home.lon_deg * 1e7),
                                    int(home.alt_m * 1000), 0.0, 0.0, 0.0, [1.0, 0, 0, 0],
                                    0.0, 0.0, 0.0)


def global_position(mav: mavlink.MAVLink, boot_ms: int, home: Home,
                    position_world: np.ndarray, velocity_world: np.ndarray,
                    q_enu_flu: np.ndarray) -> mavlink.MAVLink_message:
    """GLOBAL_POSITION_INT from a flat-earth offset of home (east, north, up)."""
    heading_ned_rad = yaw_enu_to_ned(float(yaw_from_quaternion(q_enu_flu)))
    east, north, up = (float(c) for c in position_world)
    lat = home.lat_deg + math.degrees(north / _EARTH_RADIUS_M)
    lon = home.lon_deg + math.degrees(east / (_EARTH_RADIUS_M * math.cos(math.radians(lat))))
    v_ned = enu_to_ned(velocity_world)
    hdg = int(math.degrees(heading_ned_rad) % 360.0 * 100)
    return mav.global_position_int_encode(boot_ms, int(lat * 1e7), int(lon * 1e7),
                                          int((home.alt_m + up) * 1000), int(up * 1000),
                                          *(int(c * 100) for c in v_ned), hdg)


def param_replies(mav: mavlink.MAVLink, params: dict[str, float],
                  msg: mavlink.MAVLink_message) -> list[mavlink.MAVLink_message]:
    """PARAM_VALUEs answering PARAM_REQUEST_LIST / _READ / _SET (a PARAM_SET updates params).
    Unknown names get no answer, as on PX4."""
    names = sorted(params)
    kind = msg.get_type()
    if kind == "PARAM_REQUEST_LIST":
        selected = names
    elif kind == "PARAM_REQUEST_READ":
        name = names[msg.param_index] if 0 <= msg.param_index < len(names) \
            else _param_name(msg.param_id)
        selected = [name] if name in params else []
    elif kind == "PARAM_SET":
        name = _param_name(msg.param_id)
        if name not in params or not math.isfinite(msg.param_value):
            return []
        params[name] = float(msg.param_value)
        selected = [name]
    else:
        return []
    return [mav.param_value_encode(name.encode(), params[name], mavlink.MAV_PARAM_TYPE_REAL32,
                                   len(names), names.index(name)) for name in selected]


def _param_name(param_id: str | bytes) -> str:
    if isinstance(param_id, bytes):
        param_id = param_id.decode(errors="replace")
    return param_id.rstrip("\x00")

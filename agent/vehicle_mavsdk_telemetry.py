"""MAVSDK telemetry -> the agent's ENU/FLU VehicleState (part of the mavsdk backend).

Sources (as PX4 sends them): attitude quaternion and body rates from ATTITUDE_QUATERNION,
body velocity (FRD) from ODOMETRY, specific force (FRD) from HIGHRES_IMU, altitude from
LOCAL_POSITION_NED, armed and flight mode from HEARTBEAT, landed state from
EXTENDED_SYS_STATE. Callbacks run on MAVSDK's thread; readers take the lock.
"""

from __future__ import annotations

import threading
import time
from typing import Any

import numpy as np
from mavsdk.plugins.telemetry import (
    AngularVelocityBody,
    FlightMode,
    Imu,
    LandedState,
    Odometry,
    PositionVelocityNed,
    Quaternion,
    Telemetry,
)

from formation.frames import frd_to_flu, quat_ned_frd_to_enu_flu
from formation.quaternion import quat_normalize, quat_to_rotation
from formation.types import VehicleState


class TelemetryCache:
    def __init__(self, link_timeout_s: float) -> None:
        self.link_timeout_s = link_timeout_s
        self._lock = threading.Lock()
        self._q_ned_frd: np.ndarray | None = None
        self._rates_frd: np.ndarray | None = None
        self._v_body_frd: np.ndarray | None = None
        self._accel_frd = np.array([0.0, 0.0, -9.81])
        self._attitude_s = -np.inf
        self.up_m = 0.0
        self.armed = False
        self.mode = "unknown"
        self.landed_state = LandedState.UNKNOWN

    def subscribe(self, telemetry: Telemetry) -> None:
        telemetry.subscribe_attitude_quaternion(self._on_quaternion)
        telemetry.subscribe_attitude_angular_velocity_body(self._on_rates)
        telemetry.subscribe_odometry(self._on_odometry)
        telemetry.subscribe_imu(self._on_imu)
        telemetry.subscribe_position_velocity_ned(self._on_position)
        telemetry.subscribe_armed(self._on_armed)
        telemetry.subscribe_flight_mode(self._on_flight_mode)
        telemetry.subscribe_landed_state(self._on_landed_state)

    def link_ok(self) -> bool:
        return time.monotonic() - self._attitude_s < self.link_timeout_s

    def state(self) -> VehicleState | None:
        with self._lock:
            q, rates, v_body, accel = (self._q_ned_frd, self._rates_frd, self._v_body_frd,
                                       self._accel_frd)
            stamp_s = time.time() - (time.monotonic() - self._attitude_s)
        if q is None or rates is None or v_body is None:
            return None
        q_enu_flu = quat_ned_frd_to_enu_flu(quat_normalize(q))
        v_world = quat_to_rotation(q_enu_flu) @ frd_to_flu(v_body)
        return VehicleState(stamp_s=stamp_s, quaternion=q_enu_flu,
                            rates_body_rad_s=frd_to_flu(rates), velocity_world_m_s=v_world,
                            accel_body_m_s2=frd_to_flu(accel))

    # -- callbacks (MAVSDK thread) ---------------------------------------------------------
    def _on_quaternion(self, q: Quaternion, _ud: Any) -> None:
        value = np.array([q.w, q.x, q.y, q.z], float)
        if np.all(np.isfinite(value)) and np.linalg.norm(value) > 0.5:
            with self._lock:
                self._q_ned_frd, self._attitude_s = value, time.monotonic()

    def _on_rates(self, w: AngularVelocityBody, _ud: Any) -> None:
        value = np.array([w.roll_rad_s, w.pitch_rad_s, w.yaw_rad_s], float)
        if np.all(np.isfinite(value)):
            with self._lock:
                self._rates_frd = value

    def _on_odometry(self, odometry: Odometry, _ud: Any) -> None:
        v = odometry.velocity_body
        value = np.array([v.x_m_s, v.y_m_s, v.z_m_s], float)
        if np.all(np.isfinite(value)):
            with self._lock:
                self._v_body_frd = value

    def _on_imu(self, imu: Imu, _ud: Any) -> None:
        a = imu.acceleration_frd
        value = np.array([a.forward_m_s2, a.right_m_s2, a.down_m_s2], float)
        if np.all(np.isfinite(value)):
            with self._lock:
                self._accel_frd = value

    def _on_position(self, pv: PositionVelocityNed, _ud: Any) -> None:
        self.up_m = -float(pv.position.down_m)

    def _on_armed(self, armed: bool, _ud: Any) -> None:
        self.armed = bool(armed)

    def _on_flight_mode(self, mode: int, _ud: Any) -> None:
        self.mode = FlightMode(mode).name.lower()

    def _on_landed_state(self, state: int, _ud: Any) -> None:
        self.landed_state = LandedState(state)

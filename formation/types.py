"""Small frozen records passed between the vehicle, the sensors and the controllers."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class VehicleState:
    """What the vehicle's own sensors (or PX4 telemetry) report, in ENU/FLU."""

    stamp_s: float
    quaternion: np.ndarray = field(repr=False)
    """[qw, qx, qy, qz], body (FLU) to world (ENU)."""
    rates_body_rad_s: np.ndarray = field(repr=False)
    velocity_world_m_s: np.ndarray = field(repr=False)
    accel_body_m_s2: np.ndarray = field(default_factory=lambda: np.zeros(3), repr=False)


@dataclass(frozen=True)
class ThrustRates:
    """A command for the rate loop: collective thrust (N) and body rates (rad/s, FLU)."""

    thrust_n: float
    rates_body_rad_s: np.ndarray = field(repr=False)

    def is_finite(self) -> bool:
        return bool(np.isfinite(self.thrust_n) and np.all(np.isfinite(self.rates_body_rad_s)))


@dataclass(frozen=True)
class VelocityYawRate:
    """A command for the cascaded loops: yaw-frame velocity (m/s) and yaw rate (rad/s)."""

    velocity_yaw_m_s: np.ndarray = field(repr=False)
    yaw_rate_rad_s: float


@dataclass(frozen=True)
class Detection:
    """Agent `observer`'s camera sees agent `target`: a body-frame unit bearing and a range
    from its apparent size (simulator.sensors.emulate_detections)."""

    observer: int
    target: int
    bearing_body: np.ndarray = field(repr=False)
    distance_m: float
    stamp_s: float


@dataclass(frozen=True)
class BearingMeasurement:
    """Agent `observer` measures unit bearing `bearing` to agent `target` at stamp_s."""

    observer: int
    target: int
    bearing: np.ndarray = field(repr=False)
    stamp_s: float
    frame: str = "yaw"
    """'yaw' (re-projected, (7)) or 'body' (camera frame)."""

"""The vehicle model's parameters: one documented dataclass, overridable from TOML.

Defaults are the authors' 1 kg quadrotor from their public Simulink model (see
../shared/reference/equations.md, "Defaults from the authors' public Simulink model").
"""

from __future__ import annotations

import math
import tomllib
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

from formation.errors import ConfigError

GRAVITY_M_S2 = 9.81


DEFAULT_TILT_MAX_DEG = 35.0
"""The vehicle's tilt limit (deg): its velocity cascade's and the NMPC's soft bound's default."""


@dataclass(frozen=True)
class VehicleParams:
    mass_kg: float = 1.0
    inertia_kg_m2: tuple[float, float, float] = (3e-3, 3e-3, 6e-3)
    """Diagonal of the inertia matrix, body frame (FLU)."""
    arm_length_m: float = 0.17
    """Centre to rotor distance of the X frame; two vehicles closer than two arm lengths
    touch (contact_distance_m)."""
    thrust_coeff: float = 3.6e-6
    """kt: rotor thrust = kt * Omega^2 (N / (rad/s)^2)."""
    drag_coeff: float = 5.4e-8
    """kd: rotor drag torque = kd * Omega^2 (N m / (rad/s)^2)."""
    rotor_speed_min_rad_s: float = 400.0
    rotor_speed_max_rad_s: float = 1150.0
    motor_gain_1_s: float = 25.0
    """First-order motor response Omega' = gain * (Omega_cmd - Omega) (time constant 40 ms)."""
    thrust_max_fraction: float = 0.85
    """Usable share of the rotors' peak thrust for the controller's bound."""
    thrust_min_n: float = 2.5
    """Lower thrust bound for controllers (0.25 * m * 10)."""
    rates_xy_max_rad_s: float = 3.0
    """Bound on commanded roll and pitch rates (20)."""
    rate_z_max_rad_s: float = 1.5
    """Bound on commanded yaw rate (20)."""
    rate_p_gain: float = 50.0
    """Roll/pitch body-rate P gain (1/s): angular acceleration per rad/s of rate error.
    (The authors' model uses 0.5 on its own scaling; 50 with the D gain below gives a 90 %
    rise in about 75 ms with the 40 ms motors, see simulator/README.md.)"""
    rate_d_gain: float = 1.2
    """Roll/pitch body-rate D gain (unitless, on the measured rate; no integrator)."""
    rate_yaw_p_gain: float = 20.0
    """Yaw body-rate P gain (1/s); no D (the yaw axis has little torque authority)."""
    velocity_p_gain: float = 2.0
    attitude_p_gain: float = 5.0
    """Tilt P gain (1/s), rate setpoint per rad of tilt error. The authors' model uses 2; with
    velocity P 2 that cascade rings (about 10 % overshoot), 5 keeps it near 2 %."""
    attitude_d_gain: float = 0.1
    """Tilt D gain (unitless), on the measured roll/pitch rate."""
    tilt_max_rad: float = math.radians(DEFAULT_TILT_MAX_DEG)
    """Tilt limit of the cascaded velocity loop (the NMPC's soft bound has the same default:
    NmpcConfig.tilt_limit_deg)."""
    # Sensor noise: standard deviations of Gaussian noise. The authors' public model
    # (SimSetup/setDefaultDroneParams.m; MultiQuadInit.m camera_noise.perp) has the same
    # numbers but, per equations.md's second reading of their Simulink model, as full widths
    # of uniform noise (value * (rand - 0.5)): a standard deviation of value / sqrt(12), 3.46x
    # smaller than ours. authors_noise_std() gives that standard deviation (the Monte Carlo's
    # --noise authors-std); --noise uniform flies their shape (simulator.sensors.draw_noise).
    noise_position_m: float = 0.05
    noise_velocity_m_s: float = 0.1
    noise_attitude_rad: float = 0.05
    noise_gyro_rad_s: float = 0.1
    noise_accel_m_s2: float = 0.1
    noise_bearing: float = 0.05
    """Camera bearing noise across the line of sight (unitless)."""

    @property
    def weight_n(self) -> float:
        return self.mass_kg * GRAVITY_M_S2

    @property
    def rotor_thrust_peak_n(self) -> float:
        return 4.0 * self.thrust_coeff * self.rotor_speed_max_rad_s**2

    @property
    def thrust_max_n(self) -> float:
        return self.thrust_max_fraction * self.rotor_thrust_peak_n

    @property
    def contact_distance_m(self) -> float:
        """Centre distance below which two vehicles collide: two arm lengths (rotors touch)."""
        return 2.0 * self.arm_length_m

    @property
    def hover_thrust_normalized(self) -> float:
        """Hover thrust as a fraction of the peak rotor thrust (PX4's MPC_THR_HOVER)."""
        return self.weight_n / self.rotor_thrust_peak_n

    def authors_noise_std(self) -> VehicleParams:
        """The noise values read as the authors' uniform full widths: sigma / sqrt(12)."""
        k = 1.0 / math.sqrt(12.0)
        return replace(self, noise_position_m=self.noise_position_m * k,
                       noise_velocity_m_s=self.noise_velocity_m_s * k,
                       noise_attitude_rad=self.noise_attitude_rad * k,
                       noise_gyro_rad_s=self.noise_gyro_rad_s * k,
                       noise_accel_m_s2=self.noise_accel_m_s2 * k,
                       noise_bearing=self.noise_bearing * k)

    def without_noise(self) -> VehicleParams:
        return replace(self, noise_position_m=0.0, noise_velocity_m_s=0.0,
                       noise_attitude_rad=0.0, noise_gyro_rad_s=0.0, noise_accel_m_s2=0.0,
                       noise_bearing=0.0)


def vehicle_params_from_dict(data: dict, path: str | Path | None = None) -> VehicleParams:
    """Override the defaults with the keys of a [vehicle] table; unknown keys are errors."""
    known = {f.name: f for f in fields(VehicleParams)}
    overrides: dict[str, Any] = {}
    for key, value in data.items():
        if key not in known:
            raise ConfigError(path, f"vehicle.{key}", "unknown parameter")
        if key == "inertia_kg_m2":
            if not (isinstance(value, list) and len(value) == 3
                    and all(isinstance(v, int | float) and v > 0 for v in value)):
                raise ConfigError(path, f"vehicle.{key}",
                                  f"expected 3 positive numbers, got {value!r}")
            value = tuple(float(v) for v in value)
        elif isinstance(value, bool) or not isinstance(value, int | float) \
                or not math.isfinite(value):
            raise ConfigError(path, f"vehicle.{key}", f"expected a finite number, got {value!r}")
        overrides[key] = value if key == "inertia_kg_m2" else float(value)
    return replace(VehicleParams(), **overrides)


def load_vehicle_params(path: str | Path) -> VehicleParams:
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except (OSError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(path, "<file>", str(exc)) from None
    return vehicle_params_from_dict(data.get("vehicle", data), path)

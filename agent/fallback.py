"""Safe commands used when the controller cannot be trusted (clamped, like every command,
by agent.command.CommandGate before a backend)."""

from __future__ import annotations

import numpy as np

from formation.quaternion import euler_from_quaternion
from formation.types import ThrustRates, VehicleState
from formation.vehicle import VehicleParams

LEVELLING_GAIN_1_S = 2.0


def level_hover_command(state: VehicleState | None, params: VehicleParams) -> ThrustRates:
    """Hover thrust, body rates that level the vehicle, no yaw rate."""
    if state is None or not np.all(np.isfinite(state.quaternion)):
        return ThrustRates(params.weight_n, np.zeros(3))
    roll, pitch, _ = euler_from_quaternion(state.quaternion)
    tilt_cos = max(float(np.cos(roll) * np.cos(pitch)), 0.5)
    rates = np.array([-LEVELLING_GAIN_1_S * float(roll), -LEVELLING_GAIN_1_S * float(pitch), 0.0])
    return ThrustRates(params.weight_n / tilt_cos, rates)


def braking_hover_command(state: VehicleState | None, params: VehicleParams,
                          yaw_rate_rad_s: float = 0.0) -> ThrustRates:
    """Hold: the velocity and attitude loops driving the vehicle to rest, level, turning at
    `yaw_rate_rad_s` (default none: a camera search turns, AgentCore.step).

    A moving vehicle brakes instead of drifting on; without a state, a level hover."""
    if state is None or not (np.all(np.isfinite(state.quaternion))
                             and np.all(np.isfinite(state.velocity_world_m_s))):
        return level_hover_command(state, params)
    from formation.cascade import velocity_to_thrust_rates
    from formation.types import VelocityYawRate

    rest = VelocityYawRate(velocity_yaw_m_s=np.zeros(3), yaw_rate_rad_s=float(yaw_rate_rad_s))
    return velocity_to_thrust_rates(rest, state, params)


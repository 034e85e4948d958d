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


CLEARANCE_GAIN_1_S = 2.0
"""A hold's clearance velocity per metre inside the clearance radius (clearance_velocity)."""
CLEARANCE_SPEED_M_S = 0.5
"""The fastest a hold backs away from what it detects."""


def clearance_velocity(offsets_yaw: list[tuple[np.ndarray, float]], radius_m: float
                       ) -> np.ndarray:
    """A hold's horizontal velocity (yaw frame) away from the vehicles it knows of closer
    than radius_m: each (unit direction, distance) pushes CLEARANCE_GAIN_1_S (radius - d)
    straight away from it, horizontally (never down towards the ground); the sum is capped
    at CLEARANCE_SPEED_M_S. Nothing that close: zero, the plain braking hold."""
    push = np.zeros(3)
    for direction, distance in offsets_yaw:
        away = -np.array([direction[0], direction[1], 0.0])
        norm = float(np.linalg.norm(away))
        if distance < radius_m and norm > 1e-6:
            push += CLEARANCE_GAIN_1_S * (radius_m - distance) * away / norm
    speed = float(np.linalg.norm(push))
    return push if speed <= CLEARANCE_SPEED_M_S else push * (CLEARANCE_SPEED_M_S / speed)


def braking_hover_command(state: VehicleState | None, params: VehicleParams,
                          yaw_rate_rad_s: float = 0.0,
                          velocity_yaw_m_s: np.ndarray | None = None) -> ThrustRates:
    """Hold: the velocity and attitude loops driving the vehicle to rest (or, given, to
    velocity_yaw_m_s: clearance_velocity), level, turning at `yaw_rate_rad_s` (default
    none: a camera search turns, AgentCore.step).

    A moving vehicle brakes instead of drifting on; without a state, a level hover."""
    if state is None or not (np.all(np.isfinite(state.quaternion))
                             and np.all(np.isfinite(state.velocity_world_m_s))):
        return level_hover_command(state, params)
    from formation.cascade import velocity_to_thrust_rates
    from formation.types import VelocityYawRate

    target = np.zeros(3) if velocity_yaw_m_s is None else np.asarray(velocity_yaw_m_s, float)
    rest = VelocityYawRate(velocity_yaw_m_s=target, yaw_rate_rad_s=float(yaw_rate_rad_s))
    return velocity_to_thrust_rates(rest, state, params)


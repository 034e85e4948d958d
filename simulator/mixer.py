"""X-frame mixer (5): rotor speeds <-> wrench [f, tau_x, tau_y, tau_z] (N, N m), body FLU.

Rotor order and spin directions follow PX4's quad-X numbering, written in FLU:

    rotor  position (x fwd, y left)   spin (seen from above)   yaw torque on the body
    1      front-right (+d, -d)       counter-clockwise        -kd Omega^2
    2      rear-left   (-d, +d)       counter-clockwise        -kd Omega^2
    3      front-left  (+d, +d)       clockwise                +kd Omega^2
    4      rear-right  (-d, -d)       clockwise                +kd Omega^2

with d = arm_length / sqrt(2). Rotor p at r_p = (x_p, y_p, 0) with thrust t_p = kt Omega_p^2
along body z gives tau = r_p x (0, 0, t_p) = (y_p t_p, -x_p t_p, 0); the drag torque is the
reaction to the rotor's spin (a counter-clockwise rotor yaws the body clockwise).
"""

from __future__ import annotations

import math

import numpy as np

from formation.vehicle import VehicleParams

ROTOR_YAW_SIGNS = np.array([-1.0, -1.0, 1.0, 1.0])
"""Sign of each rotor's drag torque about body z (FLU), rotors 1..4."""
ROTOR_POSITIONS_UNIT = np.array([[1.0, -1.0], [-1.0, 1.0], [1.0, 1.0], [-1.0, -1.0]])
"""(x, y) of rotors 1..4 in units of d = arm_length / sqrt(2)."""


def mixer_matrix(params: VehicleParams) -> np.ndarray:
    """Gamma (4, 4): [f, tau_x, tau_y, tau_z] = Gamma @ [Omega_1^2 .. Omega_4^2]."""
    kt, kd = params.thrust_coeff, params.drag_coeff
    d = params.arm_length_m / math.sqrt(2.0)
    x, y = ROTOR_POSITIONS_UNIT[:, 0] * d, ROTOR_POSITIONS_UNIT[:, 1] * d
    return np.stack([kt * np.ones(4), kt * y, -kt * x, kd * ROTOR_YAW_SIGNS])


def rotor_speeds_to_wrench(params: VehicleParams, rotor_speeds_rad_s: np.ndarray) -> np.ndarray:
    """Forward mixer (5) for (..., 4) rotor speeds: (..., 4) wrench [f, tau_x, tau_y, tau_z]."""
    omega = np.asarray(rotor_speeds_rad_s, float)
    return (omega * np.abs(omega)) @ mixer_matrix(params).T


class InverseMixer:
    """Wrench -> rotor speed commands, clipped to [rotor_speed_min, rotor_speed_max].

    A wrench that the rotors can produce is inverted exactly. Otherwise, with `prioritize`
    (the default), saturation is handled like PX4's mixer: first the
    collective thrust is shifted (all four squared speeds by one amount) so that thrust with
    roll and pitch torque fits the range, then the yaw torque (the weakest axis, lowest
    priority) is scaled down to what still fits; anything left is clipped per rotor.
    Without it, the exact inverse Omega^2 = Gamma^-1 [f, tau] is clipped per rotor.
    """

    def __init__(self, params: VehicleParams, *, prioritize: bool = True) -> None:
        gamma_inv = np.linalg.inv(mixer_matrix(params))
        self._gamma_inv_t = gamma_inv.T.copy()
        self._yaw_column = gamma_inv[:, 3].copy()
        self._lo = params.rotor_speed_min_rad_s**2
        self._hi = params.rotor_speed_max_rad_s**2
        self._prioritize = prioritize

    def __call__(self, wrench: np.ndarray) -> np.ndarray:
        """(..., 4) wrench [f (N), tau (N m)] -> (..., 4) rotor speeds (rad/s)."""
        wrench = np.asarray(wrench, float)
        if not self._prioritize:
            return np.sqrt(np.clip(wrench @ self._gamma_inv_t, self._lo, self._hi))
        lo, hi = self._lo, self._hi
        roll_pitch = wrench[..., :3] @ self._gamma_inv_t[:3]
        yaw = wrench[..., 3:4] * self._yaw_column
        exact = roll_pitch + yaw
        feasible = ((exact >= lo) & (exact <= hi)).all(axis=-1, keepdims=True)
        if feasible.all():
            return np.sqrt(exact)
        top = roll_pitch.max(axis=-1, keepdims=True)
        bottom = roll_pitch.min(axis=-1, keepdims=True)
        shift = np.where(top > hi, hi - top, 0.0)
        shift = np.where(bottom + shift < lo, np.minimum(lo - bottom, hi - top), shift)
        # Roll and pitch alone wider than the range: centre the spread, clip below.
        shift = np.where(top - bottom > hi - lo, 0.5 * (hi + lo) - 0.5 * (top + bottom), shift)
        roll_pitch = roll_pitch + shift
        room = np.where(yaw > 0.0, hi - roll_pitch, lo - roll_pitch)
        with np.errstate(all="ignore"):
            ratio = np.where(yaw != 0.0, room / yaw, np.inf)
        scale = np.clip(ratio.min(axis=-1, keepdims=True), 0.0, 1.0)
        desaturated = np.clip(roll_pitch + scale * yaw, lo, hi)
        return np.sqrt(np.where(feasible, exact, desaturated))


def wrench_to_rotor_speeds(params: VehicleParams, wrench: np.ndarray, *,
                           prioritize: bool = True) -> np.ndarray:
    """Convenience form of InverseMixer (builds the inverse each call)."""
    return InverseMixer(params, prioritize=prioritize)(wrench)


def hover_rotor_speed_rad_s(params: VehicleParams) -> float:
    """Equal rotor speed whose total thrust equals the weight."""
    return math.sqrt(params.weight_n / (4.0 * params.thrust_coeff))

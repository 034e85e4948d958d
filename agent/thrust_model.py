"""Collective thrust in newtons <-> PX4's normalised thrust setpoint (0..1).

PX4's offboard thrust is a fraction of the motors' full range, not a force. The model here
is the simplest one calibrated by what PX4 itself estimates, MPC_THR_HOVER:

    thrust_normalized = thr_hover * thrust_n / hover_thrust_n,   clipped to [0, 1]

a line through (0, 0) and (hover_thrust_n = m g, thr_hover), saturating at 1, so the
vehicle's maximum thrust is hover_thrust_n / thr_hover. For the simulator this is exact
(its endpoint maps u -> u * rotor_thrust_peak_n and MPC_THR_HOVER = m g / peak). On a real
vehicle with thrust ~ motor command^2 it is exact at hover and errs away from it; PX4's
THR_MDL_FAC linearises the motors, which makes the line a good approximation there too.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from formation.vehicle import VehicleParams


@dataclass(frozen=True)
class ThrustModel:
    hover_thrust_n: float
    """Thrust at hover (m g), N."""
    thr_hover: float
    """Normalised thrust at hover (PX4's MPC_THR_HOVER), 0..1."""

    def __post_init__(self) -> None:
        if not (self.hover_thrust_n > 0 and 0.0 < self.thr_hover <= 1.0):
            raise ValueError(f"need hover thrust > 0 N and 0 < thr_hover <= 1, got {self}")

    @classmethod
    def from_params(cls, params: VehicleParams, thr_hover: float | None = None) -> ThrustModel:
        """Calibrated from MPC_THR_HOVER (thr_hover) or, without it, the vehicle model."""
        hover = params.hover_thrust_normalized if thr_hover is None else thr_hover
        return cls(params.weight_n, float(hover))

    @property
    def max_thrust_n(self) -> float:
        return self.hover_thrust_n / self.thr_hover

    def normalized(self, thrust_n: float) -> float:
        """N -> 0..1; non-finite thrust gives the hover value."""
        if not math.isfinite(thrust_n):
            return self.thr_hover
        return min(max(self.thr_hover * thrust_n / self.hover_thrust_n, 0.0), 1.0)

    def newtons(self, thrust_normalized: float) -> float:
        return min(max(thrust_normalized, 0.0), 1.0) * self.max_thrust_n

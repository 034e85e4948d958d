"""The controller contract: how every controller's output becomes the vehicle command.

1. A controller answers one control step with either thrust and body rates (the NMPC) or a
   yaw-frame velocity and a yaw rate (the rigidity baseline).
2. `AgentCore.step` turns a velocity into thrust and body rates with
   `formation.cascade.velocity_to_thrust_rates` (the one owner of that conversion), once per
   control step, at the agent's control rate: 50 Hz in the swarm and `formation fly`, the
   campaign's `rate_hz` in the Monte Carlo. `ControlStep.thrust_rates` is therefore always
   the vehicle command, whichever controller ran; `ControlStep.velocity_yaw_rate` only
   records the rigidity baseline's setpoint.
3. `CommandGate` is the one clamp, the last step before a backend (`AgentProcess._send` in
   the swarm; `campaign.flight.apply_command` in `formation fly` and the Monte Carlo): a
   non-finite command becomes hover, anything else is clamped to `CommandBounds`, read from
   `VehicleParams` (20) only. Controllers, fallbacks and backends do not clamp.

One study factor departs from 2 on purpose: the Monte Carlo's `--inner-loop authors` sends the
rigidity baseline's velocity setpoint to the simulated vehicle's velocity mode, flown by the
authors' own loop (`campaign.flight.apply_command`, `simulator/authors_loop.py`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from formation.types import ThrustRates
from formation.vehicle import VehicleParams


@dataclass(frozen=True)
class CommandBounds:
    """Thrust (N) and body-rate (rad/s, FLU) bounds of a vehicle command (20)."""

    thrust_min_n: float
    thrust_max_n: float
    rates_max_rad_s: tuple[float, float, float]

    @classmethod
    def of(cls, params: VehicleParams) -> CommandBounds:
        xy, z = params.rates_xy_max_rad_s, params.rate_z_max_rad_s
        return cls(params.thrust_min_n, params.thrust_max_n, (xy, xy, z))

    def contains(self, command: ThrustRates) -> bool:
        """Finite and within the bounds."""
        rates = np.asarray(command.rates_body_rad_s, float)
        return bool(command.is_finite()
                    and self.thrust_min_n <= command.thrust_n <= self.thrust_max_n
                    and np.all(np.abs(rates) <= np.asarray(self.rates_max_rad_s)))


class CommandGate:
    """The one clamp before a backend; counts what it had to change."""

    def __init__(self, params: VehicleParams) -> None:
        self.bounds = CommandBounds.of(params)
        self._hover = ThrustRates(params.weight_n, np.zeros(3))
        self._rates_max = np.asarray(self.bounds.rates_max_rad_s, float)
        self.replaced_nonfinite = 0
        """Commands with a non-finite value, replaced by hover (level, zero rates)."""
        self.clamped = 0
        """Commands clamped to the thrust or rate bounds."""

    def __call__(self, command: ThrustRates) -> ThrustRates:
        if not command.is_finite():
            self.replaced_nonfinite += 1
            return ThrustRates(self._hover.thrust_n, self._hover.rates_body_rad_s.copy())
        if self.bounds.contains(command):
            return command
        self.clamped += 1
        b = self.bounds
        return ThrustRates(
            float(np.clip(command.thrust_n, b.thrust_min_n, b.thrust_max_n)),
            np.clip(np.asarray(command.rates_body_rad_s, float), -self._rates_max,
                    self._rates_max))

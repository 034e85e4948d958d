"""One NMPC instance per simulated agent, built once per process and reused across flights."""

from __future__ import annotations

import math
from dataclasses import replace

from agent.nmpc import BearingNmpc, NmpcConfig
from formation.vehicle import VehicleParams


def lockstep_nmpc_config(rate_hz: float) -> NmpcConfig:
    """The shipped NMPC for simulated time: the warm start shifted by the controller period,
    and no wall-clock budget (results must not depend on the machine's load)."""
    return replace(NmpcConfig(), control_period_s=1.0 / rate_hz, time_budget_ms=math.inf)


class NmpcPool:
    """Lazily builds BearingNmpc instances; hands them out reset, one per agent index."""

    def __init__(self, params: VehicleParams, config: NmpcConfig | None = None) -> None:
        self.params = params
        self.config = config or NmpcConfig()
        self._solvers: list[BearingNmpc] = []

    def __call__(self, index: int) -> BearingNmpc:
        while len(self._solvers) <= index:
            self._solvers.append(BearingNmpc(self.config, self.params))
        solver = self._solvers[index]
        solver.reset()
        return solver

"""One NMPC instance per simulated agent, built once per process and reused across flights."""

from __future__ import annotations

from agent.nmpc import BearingNmpc, NmpcConfig
from formation.vehicle import VehicleParams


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

"""The agent process's NMPC with a CPU clock on its solves (AgentStatus.solve_s).

A solve's own solve_ms is wall time: on a loaded machine it counts the time the thread was
pre-empted inside the native call. `formation bench swarm` prints the CPU per agent without
the solver, so the solver's share must be CPU time: the thread's, around each solve.
"""

from __future__ import annotations

import time

from agent.nmpc import BearingNmpc, NmpcInputs, NmpcResult


class CpuTimedNmpc(BearingNmpc):
    """BearingNmpc that sums the thread CPU time of its solves (inputs packed, C step)."""

    solve_cpu_s: float = 0.0

    def solve(self, inputs: NmpcInputs) -> NmpcResult:
        start = time.thread_time()
        try:
            return super().solve(inputs)
        finally:
            self.solve_cpu_s += time.thread_time() - start

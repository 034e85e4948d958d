"""`formation bench swarm`: headless swarms of growing size on this machine.

For each size it flies a swarm for a fixed time and prints, from the agents' statuses and
the simulator's stats over the flight: missed deadlines (as a share of the nominal 50 Hz
control ticks), timer-fallback steps, the solve time's p50/p95/p99 (the worst agent's, from
the 5 Hz status samples), the bearing -> command latency p50/p99 (the simulator's: a bearing's
stamp to the command built on it arriving at the vehicle), CPU per agent (psutil: user +
system time of each agent process) split into the solver (the status's solve_s: thread CPU
time around each NMPC solve, agent/solver_clock.py), the Python around it in the control
step (control_cpu_s - solve_s) and the rest (I/O: receiving, sending, publishing, Zenoh's
threads); "non-solver" is the whole process minus the solver. Also received samples/s per
agent, the simulator's CPU and slip over the flight (from the stats file it rewrites every
second; the slip since its start, mostly while the agents start, beside it), the final error,
and the load average (other sessions may share the machine). After each flight (outside the
measured window) it sends one `emergency_stop` and prints when the last vehicle's braking
command arrived (launcher/estop_probe.py).
"""

from __future__ import annotations

import json
import os
import socket
import threading
import time
from pathlib import Path

import numpy as np
import psutil
import typer
from rich.console import Console
from rich.table import Table

from formation.cache import new_run_dir
from formation.spec import load_formation
from launcher.estop_probe import measure_estop
from launcher.report import SwarmObserver
from launcher.swarm import SWARM_REALTIME_PRIORITY_HELP, SwarmPlan, run_swarm
from launcher.swarm_cli import check_swarm_realtime_priority, resolve_swarm_formation
from transport.lifecycle import stop_on_signals

RATE_HZ = 50.0


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def process_cpu_s(pid: int) -> float | None:
    try:
        times = psutil.Process(pid).cpu_times()
    except psutil.Error:
        return None
    return float(times.user + times.system)


class FlightSampler:
    """Agent, simulator and ground-station CPU times and the agents' status counters at the
    start and the end of the flight (called by run_swarm while the swarm flies)."""

    def __init__(self, log_dir: Path) -> None:
        self.log_dir = log_dir
        self.start: dict | None = None
        self.end: dict | None = None
        self.observer: SwarmObserver | None = None

    def snapshot(self, observer: SwarmObserver) -> dict:
        pids = json.loads((self.log_dir / "pids.json").read_text())
        cpu = {name: c for name, pid in pids.items()
               if (name.startswith("agent-") or name in ("sim", "gs"))
               and (c := process_cpu_s(pid)) is not None}
        statuses = dict(observer.statuses)
        return {"t": time.monotonic(), "cpu": cpu, "load": os.getloadavg()[0],
                "sim_slip": _sim_slip_s(self.log_dir / "sim-stats.json"),
                "misses": {i: s.deadline_misses for i, s in statuses.items()},
                "control_cpu": {i: s.control_cpu_s for i, s in statuses.items()},
                "solve": {i: s.solve_s for i, s in statuses.items()},
                "received": {i: s.received_samples for i, s in statuses.items()},
                "timer": {i: s.timer_ticks for i, s in statuses.items()}}

    def __call__(self, _t: float, observer: SwarmObserver) -> None:
        self.observer = observer
        snap = self.snapshot(observer)
        if self.start is None:
            self.start = snap
        self.end = snap


def _sim_slip_s(stats_path: Path) -> float | None:
    """The simulator's slipped time so far, from the stats file it rewrites every second."""
    try:
        return float(json.loads(stats_path.read_text())["slipped_s"])
    except (OSError, ValueError, KeyError):
        return None


def _delta(start: dict, end: dict, name: str) -> dict:
    """Per-key growth of counter `name` over the flight (keys seen at the end)."""
    return {k: v - start[name].get(k, v) for k, v in end[name].items()}


def _solve_percentiles(observer: SwarmObserver | None) -> tuple[float, float, float]:
    """The worst agent's solve-time p50, p95, p99 (ms) from its status samples."""
    if observer is None:
        return 0.0, 0.0, 0.0
    per_agent = [np.percentile(v, [50, 95, 99]) for v in observer.solve_ms.values() if v]
    if not per_agent:
        return 0.0, 0.0, 0.0
    worst = np.max(np.array(per_agent), axis=0)
    return float(worst[0]), float(worst[1]), float(worst[2])


def _worst_ms(latencies: dict[int, float | None]) -> float | None:
    """The last vehicle's braking command after the stop (ms); None if one never came."""
    if not latencies or any(v is None for v in latencies.values()):
        return None
    return 1e3 * max(v for v in latencies.values() if v is not None)


def bench_one(n: int, duration_s: float, controller: str, vehicle: str,
              stop: threading.Event, zenoh_mode: str = "peer",
              realtime_priority: int = 0) -> dict:
    log_dir = new_run_dir(f"bench-swarm-{n}")
    path = resolve_swarm_formation(None, n, log_dir)
    plan = SwarmPlan(spec_path=path, spec=load_formation(path), duration_s=duration_s,
                     controller=controller, vehicle=vehicle, log_dir=log_dir,
                     listen=f"tcp/127.0.0.1:{free_tcp_port()}",
                     mavlink_base_port=30000 + 64 * (n % 100), zenoh_mode=zenoh_mode,
                     realtime_priority=realtime_priority)
    sampler = FlightSampler(log_dir)
    estop: dict[int, float | None] = {}

    def emergency_stop(observer: SwarmObserver) -> None:
        estop.update(measure_estop(observer.bus, list(plan.spec.ids)))

    report = run_swarm(plan, stop, sampler, after_flight=emergency_stop)
    start, end = sampler.start, sampler.end
    if start is None or end is None:
        raise RuntimeError(f"the {n}-agent swarm ended before it was sampled (logs: {log_dir})")
    wall = max(end["t"] - start["t"], 1e-6)
    cpu = _delta(start, end, "cpu")
    agent_cpu = [v / wall for k, v in cpu.items() if k.startswith("agent-")]
    control_cpu = [v / wall for v in _delta(start, end, "control_cpu").values()]
    solve = [v / wall for v in _delta(start, end, "solve").values()]
    received = [v / wall for v in _delta(start, end, "received").values()]
    misses = sum(_delta(start, end, "misses").values())
    timer = sum(_delta(start, end, "timer").values())
    ticks = RATE_HZ * wall * n
    p50, p95, p99 = _solve_percentiles(sampler.observer)
    cpu_per_agent = sum(agent_cpu) / max(len(agent_cpu), 1)
    control_per_agent = sum(control_cpu) / max(len(control_cpu), 1)
    solver_per_agent = sum(solve) / max(len(solve), 1)
    return {"agents": n, "vehicle": vehicle, "zenoh_mode": zenoh_mode,
            "realtime_priority": realtime_priority, "flight_s": wall,
            "deadline_misses": misses,
            "missed_share": misses / ticks, "timer_ticks": timer,
            "solve_ms_p50": p50, "solve_ms_p95": p95, "solve_ms_p99": p99,
            "latency_ms_p50": report.latency_ms_p50, "latency_ms_p99": report.latency_ms_p99,
            "cpu_per_agent": cpu_per_agent, "cpu_per_agent_solver": solver_per_agent,
            "cpu_per_agent_step_python": control_per_agent - solver_per_agent,
            "cpu_per_agent_io": cpu_per_agent - control_per_agent,
            "cpu_per_agent_non_solver": cpu_per_agent - solver_per_agent,
            "received_per_agent_per_s": sum(received) / max(len(received), 1),
            "sim_cpu": cpu.get("sim", 0.0) / wall, "gs_cpu": cpu.get("gs", 0.0) / wall,
            "sim_slip_s": None if start["sim_slip"] is None or end["sim_slip"] is None
            else end["sim_slip"] - start["sim_slip"],
            "sim_slip_since_start_s": report.sim_slipped_s,
            "final_error_deg": report.final_error_deg,
            "estop_ms": {str(i): None if v is None else 1e3 * v for i, v in estop.items()},
            "estop_ms_worst": _worst_ms(estop),
            "load_avg_1min": [start["load"], end["load"]], "cores": psutil.cpu_count()}


def _seconds(value: float | None) -> str:
    return "?" if value is None else f"{value:.2f} s"


def _table(rows: list[dict], controller: str, vehicle: str) -> Table:
    priority = rows[0]["realtime_priority"] if rows else 0
    scheduler = f"SCHED_FIFO {priority}" if priority else "normal scheduler"
    table = Table(title=f"swarm benchmark ({controller}, {vehicle}, {scheduler}, "
                        f"{psutil.cpu_count()} cores)")
    for column in ("agents", "missed deadlines", "timer steps", "solve p50/p95/p99 ms",
                   "latency p50/p99 ms",
                   "CPU/agent solver + step py + I/O = non-solver", "recv/s/agent",
                   "sim CPU, slip in flight", "gs CPU", "final error deg",
                   "e-stop -> all braking ms", "load avg"):
        table.add_column(column, justify="right")
    for r in rows:
        table.add_row(
            str(r["agents"]), f"{r['deadline_misses']} ({100 * r['missed_share']:.2f} %)",
            str(r["timer_ticks"]),
            f"{r['solve_ms_p50']:.2f} / {r['solve_ms_p95']:.2f} / {r['solve_ms_p99']:.2f}",
            f"{r['latency_ms_p50'] or 0:.1f} / {r['latency_ms_p99'] or 0:.1f}",
            f"{100 * r['cpu_per_agent_solver']:.1f} + {100 * r['cpu_per_agent_step_python']:.1f}"
            f" + {100 * r['cpu_per_agent_io']:.1f} = {100 * r['cpu_per_agent_non_solver']:.1f} %",
            f"{r['received_per_agent_per_s']:.0f}",
            f"{100 * r['sim_cpu']:.0f} %, {_seconds(r['sim_slip_s'])} "
            f"({r['sim_slip_since_start_s'] or 0:.1f} s since its start)",
            f"{100 * r['gs_cpu']:.0f} %",
            f"{r['final_error_deg'] if r['final_error_deg'] is not None else float('nan'):.2f}",
            "not all" if r["estop_ms_worst"] is None else f"{r['estop_ms_worst']:.0f}",
            f"{r['load_avg_1min'][0]:.1f} -> {r['load_avg_1min'][1]:.1f}")
    return table


def bench_swarm(
    agents: str = typer.Option("4,8,16", help="Swarm sizes."),
    duration: float = typer.Option(15.0, help="Flight seconds per size."),
    controller: str = typer.Option("mpc"),
    vehicle: str = typer.Option("zenoh", help="zenoh (the direct path) or mavsdk."),
    zenoh_mode: str = typer.Option("peer", help="peer (the processes mesh, the default) or "
                                   "client (each has one link, to the launcher's router)."),
    json_file: Path | None = typer.Option(None, "--json", help="Write the rows (a list with "
                                          "agents, missed_share, solve_ms_p99, "
                                          "latency_ms_p99, cpu_per_agent(_solver, "
                                          "_step_python, _io, _non_solver), "
                                          "received_per_agent_per_s, sim_slip_s, "
                                          "final_error_deg, load_avg_1min, ...) here."),
    realtime_priority: int = typer.Option(0, help=SWARM_REALTIME_PRIORITY_HELP),
) -> None:
    """Fly headless swarms of each size; print misses, timer steps, solve and latency
    percentiles, CPU per agent (solver + the control step's Python + I/O, and the
    non-solver sum), received samples/s, the simulator's CPU and slip, the final error, the
    emergency stop's latency (after the flight: gs/command emergency_stop -> the last
    vehicle's braking command) and the load average."""
    console = Console(width=max(Console().width, 150))
    # SIGTERM or Ctrl-C stops the swarm in flight, leaving no orphan
    stop = stop_on_signals(report_slow_shutdown=False)
    if zenoh_mode not in ("peer", "client"):
        raise typer.BadParameter(f"--zenoh-mode {zenoh_mode!r}: peer or client")
    check_swarm_realtime_priority(realtime_priority)
    rows = []
    for n in (int(x) for x in agents.split(",")):
        if stop.is_set():
            break
        console.print(f"flying {n} agents for {duration:.0f} s ...")
        rows.append(bench_one(n, duration, controller, vehicle, stop, zenoh_mode,
                              realtime_priority))
    console.print(_table(rows, controller, vehicle))
    if json_file:
        json_file.write_text(json.dumps(rows, indent=1))

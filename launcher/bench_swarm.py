"""`formation bench swarm`: headless swarms of growing size on this machine.

For each size it flies a swarm for a fixed time and prints deadline misses (as a share of the
agents' control ticks during the flight), solve-time and end-to-end latency percentiles, and
CPU per agent (psutil: user + system time of each agent process during the flight).
"""

from __future__ import annotations

import json
import socket
import threading
import time
from pathlib import Path

import psutil
import typer
from rich.console import Console
from rich.table import Table

from formation.cache import new_run_dir
from formation.spec import load_formation
from launcher.report import SwarmObserver
from launcher.swarm import SwarmPlan, run_swarm
from launcher.swarm_cli import resolve_swarm_formation

RATE_HZ = 50.0


def free_tcp_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class FlightSampler:
    """Agent CPU times and deadline-miss counters at the start and the end of the flight."""

    def __init__(self, log_dir: Path) -> None:
        self.log_dir = log_dir
        self.start: dict | None = None
        self.end: dict | None = None

    def snapshot(self, observer: SwarmObserver) -> dict:
        pids = json.loads((self.log_dir / "pids.json").read_text())
        cpu = {}
        for name, pid in pids.items():
            if name.startswith("agent-"):
                try:
                    times = psutil.Process(pid).cpu_times()
                    cpu[name] = times.user + times.system
                except psutil.Error:
                    pass
        misses = {i: s.deadline_misses for i, s in observer.statuses.items()}
        return {"t": time.monotonic(), "cpu": cpu, "misses": misses}

    def __call__(self, _t: float, observer: SwarmObserver) -> None:
        snap = self.snapshot(observer)
        if self.start is None:
            self.start = snap
        self.end = snap


def bench_one(n: int, duration_s: float, controller: str, vehicle: str) -> dict:
    log_dir = new_run_dir(f"bench-swarm-{n}")
    path = resolve_swarm_formation(None, n, log_dir)
    plan = SwarmPlan(spec_path=path, spec=load_formation(path), duration_s=duration_s,
                     controller=controller, vehicle=vehicle, log_dir=log_dir,
                     listen=f"tcp/127.0.0.1:{free_tcp_port()}",
                     mavlink_base_port=30000 + 64 * (n % 100))
    sampler = FlightSampler(log_dir)
    report = run_swarm(plan, threading.Event(), sampler)
    start, end = sampler.start, sampler.end
    if start is None or end is None:
        raise RuntimeError(f"the {n}-agent swarm ended before it was sampled (logs: {log_dir})")
    wall = max(end["t"] - start["t"], 1e-6)
    cpu = [(end["cpu"][k] - start["cpu"].get(k, end["cpu"][k])) / wall for k in end["cpu"]]
    misses = sum(end["misses"].get(i, 0) - start["misses"].get(i, 0) for i in end["misses"])
    ticks = RATE_HZ * wall * n
    solve = [a.solve_ms_p50 for a in report.per_agent.values()]
    solve95 = [a.solve_ms_p95 for a in report.per_agent.values()]
    return {"agents": n, "flight_s": wall, "deadline_misses": misses,
            "missed_share": misses / ticks, "solve_ms_p50": max(solve, default=0.0),
            "solve_ms_p95": max(solve95, default=0.0),
            "latency_ms_p50": report.latency_ms_p50, "latency_ms_p99": report.latency_ms_p99,
            "cpu_per_agent": sum(cpu) / max(len(cpu), 1),
            "final_error_deg": report.final_error_deg}


def bench_swarm(
    agents: str = typer.Option("4,8,16", help="Swarm sizes."),
    duration: float = typer.Option(15.0, help="Flight seconds per size."),
    controller: str = typer.Option("mpc"),
    vehicle: str = typer.Option("zenoh"),
    json_file: Path | None = typer.Option(None, "--json"),
) -> None:
    """Fly headless swarms of each size; print misses, solve/latency percentiles, CPU/agent."""
    console = Console()
    rows = []
    for n in (int(x) for x in agents.split(",")):
        console.print(f"flying {n} agents for {duration:.0f} s ...")
        rows.append(bench_one(n, duration, controller, vehicle))
    table = Table(title=f"swarm benchmark ({controller}, {vehicle}, {psutil.cpu_count()} cores)")
    for column in ("agents", "missed deadlines", "solve p50/p95 ms (worst agent)",
                   "latency p50/p99 ms", "CPU per agent", "final error deg"):
        table.add_column(column, justify="right")
    for r in rows:
        table.add_row(str(r["agents"]), f"{r['deadline_misses']} ({100 * r['missed_share']:.2f} %)",
                      f"{r['solve_ms_p50']:.2f} / {r['solve_ms_p95']:.2f}",
                      f"{r['latency_ms_p50'] or 0:.1f} / {r['latency_ms_p99'] or 0:.1f}",
                      f"{100 * r['cpu_per_agent']:.0f} %",
                      f"{r['final_error_deg'] or float('nan'):.2f}")
    console.print(table)
    if json_file:
        json_file.write_text(json.dumps(rows, indent=1))

"""Zenoh's own CPU for an agent's traffic, with no work around it (docs/runtime.md, tenth pass).

    python -m launcher.transport_floor --peers 4 --keys 2 --repeats 3

One process plays the agent: every control period (50 Hz) it drains a polled subscription
of what `--peers` peer processes publish (each one 300-byte sample per period, as a
neighbour's AgentBearings or the simulator's frame) and puts one sample on each of its
`--keys` keys (its AgentBearings and its command), to which every peer subscribes. Its CPU
(/proc/<pid>/stat, user + system) over `--duration` s is the transport's floor: what the
runtime's sessions cost before any message is built, encoded, decoded or checked.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time

import typer
import zenoh

from launcher.bench_swarm import free_tcp_port, process_cpu_s
from transport.zenoh_config import config_from_settings, open_session, peer_settings

PERIOD_S = 0.02
PAYLOAD = b"x" * 300
WARM_UP_S = 2.0


def own_cpu_s() -> float:
    cpu = process_cpu_s(os.getpid())
    assert cpu is not None  # this process
    return cpu


def run_agent(listen: str, keys: int, duration_s: float) -> dict[str, float]:
    session = open_session(config_from_settings(peer_settings([listen], [])))
    inbox = session.declare_subscriber("floor/in/**", zenoh.handlers.RingChannel(256))
    outputs = [session.declare_publisher(f"floor/out/{k}") for k in range(keys)]
    time.sleep(WARM_UP_S)
    cpu0, start, received, ticks = own_cpu_s(), time.monotonic(), 0, 0
    while time.monotonic() - start < duration_s:
        while inbox.try_recv() is not None:
            received += 1
        for output in outputs:
            output.put(PAYLOAD)
        ticks += 1
        time.sleep(max(0.0, start + ticks * PERIOD_S - time.monotonic()))
    elapsed = time.monotonic() - start
    result = {"cpu": (own_cpu_s() - cpu0) / elapsed, "received_per_s": received / elapsed,
              "puts_per_s": ticks * keys / elapsed}
    session.close()
    return result


def run_peer(connect: str, name: str, duration_s: float) -> None:
    session = open_session(config_from_settings(peer_settings(["tcp/127.0.0.1:0"], [connect])))
    inbox = session.declare_subscriber("floor/out/**", zenoh.handlers.RingChannel(256))
    output = session.declare_publisher(f"floor/in/{name}")
    start, ticks = time.monotonic(), 0
    while time.monotonic() - start < duration_s:
        while inbox.try_recv() is not None:
            pass
        output.put(PAYLOAD)
        ticks += 1
        time.sleep(max(0.0, start + ticks * PERIOD_S - time.monotonic()))
    session.close()


def one_run(peers: int, keys: int, duration_s: float, port: int) -> dict[str, float]:
    endpoint = f"tcp/127.0.0.1:{port}"
    me = [sys.executable, "-m", "launcher.transport_floor"]
    agent = subprocess.Popen([*me, "--role", "agent", "--endpoint", endpoint, "--keys",
                              str(keys), "--duration", str(duration_s)],
                             stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    time.sleep(0.5)
    others = [subprocess.Popen([*me, "--role", "peer", "--endpoint", endpoint, "--name", str(k),
                                "--duration", str(duration_s + WARM_UP_S + 2.0)],
                               stderr=subprocess.DEVNULL) for k in range(peers)]
    out, _ = agent.communicate(timeout=duration_s + 60)
    for other in others:
        other.wait(timeout=30)
    if agent.returncode != 0:
        raise RuntimeError(f"the agent process exited {agent.returncode}")
    return json.loads(out.strip().splitlines()[-1])


def main(
    peers: int = typer.Option(4, help="Peer processes, each publishing at 50 Hz."),
    keys: int = typer.Option(2, help="Keys the agent puts on at 50 Hz."),
    duration: float = typer.Option(10.0, help="Seconds measured per run."),
    repeats: int = typer.Option(3, help="Runs."),
    role: str = typer.Option("main", hidden=True),
    endpoint: str = typer.Option("", hidden=True),
    name: str = typer.Option("0", hidden=True),
) -> None:
    """Zenoh's CPU for an agent's traffic with no Python work around it."""
    if role == "agent":
        print(json.dumps(run_agent(endpoint, keys, duration)))
        return
    if role == "peer":
        run_peer(endpoint, name, duration)
        return
    from rich.console import Console
    from rich.table import Table

    table = Table(title=f"transport floor: {peers} peers, {keys} keys, 50 Hz, 300 B")
    for column in ("run", "received /s", "puts /s", "CPU of a core"):
        table.add_column(column, justify="right")
    for run in range(repeats):
        row = one_run(peers, keys, duration, free_tcp_port())
        table.add_row(str(run + 1), f"{row['received_per_s']:.0f}", f"{row['puts_per_s']:.0f}",
                      f"{100 * row['cpu']:.1f} %")
    Console().print(table)


if __name__ == "__main__":
    typer.run(main)

"""launcher.transport_floor (docs/runtime.md, tenth pass): the agent process drains what its
peers publish and its peers receive what it puts, over real Zenoh sessions in separate OS
processes, and its CPU is read from /proc."""

from __future__ import annotations

import math
import subprocess
import sys

import pytest

from launcher.bench_swarm import free_tcp_port
from launcher.transport_floor import one_run
from tests.conftest import REPO

pytestmark = pytest.mark.serial


def test_the_agent_receives_its_peers_and_its_cpu_is_measured() -> None:
    row = one_run(peers=2, keys=2, duration_s=2.0, port=free_tcp_port())
    assert row["received_per_s"] > 0 and row["puts_per_s"] > 0, row  # the peers reach it
    assert math.isfinite(row["cpu"]) and 0.0 < row["cpu"] < 1.0, row


def test_the_command_prints_its_table() -> None:
    done = subprocess.run([sys.executable, "-m", "launcher.transport_floor", "--peers", "1",
                           "--keys", "1", "--duration", "1", "--repeats", "1"], cwd=REPO,
                          capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stdout + done.stderr
    assert "transport floor" in done.stdout and "CPU of a core" in done.stdout

"""The whole simulated swarm through MAVSDK offboard attitude-rate mode (issue: MAVSDK path)."""

from __future__ import annotations

import json
import os
import signal

import pytest

from formation.cache import default_cache_dir
from formation.metrics import THRESHOLD_DEG
from formation.spec import load_formation, resolve_formation
from tests.conftest import free_port
from tests.swarm_observer import SwarmProcess, flying_swarm, pid_alive

pytestmark = [pytest.mark.serial, pytest.mark.slow]
SPEC = load_formation(resolve_formation("fig4-3"))


def test_three_agents_through_mavsdk_converge_within_15s(tmp_path):
    base = 20000 + free_port() % 20000
    args = ("--agents", "3", "--duration", "60", "--vehicle", "mavsdk",
            "--mavlink-base-port", str(base))
    with flying_swarm(tmp_path, SPEC, *args, port=free_port(),
                      flying_within_s=120) as (swarm, watcher):  # take-off included
        watcher.wait_until(lambda: watcher.error_deg() <= THRESHOLD_DEG, 15, "mean error <= 5 deg")
        os.kill(swarm.proc.pid, signal.SIGTERM)
        swarm.proc.wait(40)
        report = json.loads(swarm.report.read_text())
        assert report["vehicle"] == "mavsdk"
        assert report["mavsdk_latency_ms_p50"] is not None
        assert 0.0 < report["mavsdk_latency_ms_p50"] < 50.0
        assert report["failsafes"] == 0 or report["failsafes"] is None


def test_every_process_of_a_four_agent_mavsdk_swarm_exits_0(tmp_path):
    """Each agent lands its vehicle on SIGTERM, within its own grace; the simulator, stopped
    after them with a grace of its own, is not killed either. MAVSDK's temporary folders go
    with the agents."""
    base = 20000 + free_port() % 20000
    swarm = SwarmProcess(tmp_path, free_port(), "--agents", "4", "--duration", "10",
                         "--vehicle", "mavsdk", "--mavlink-base-port", str(base))
    try:
        pids = swarm.pids()
        assert swarm.proc.wait(240) == 0, (tmp_path / "swarm.out").read_text()[-2000:]
        report = json.loads(swarm.report.read_text())
        assert set(report["exit_codes"]) == {"sim", "gs", "agent-0", "agent-1", "agent-2",
                                             "agent-3"}
        assert all(code == 0 for code in report["exit_codes"].values()), report["exit_codes"]
        assert not any(pid_alive(pid) for pid in pids.values())
        for name in ("agent-0", "agent-1", "agent-2", "agent-3"):
            log = swarm.log(name)
            assert "shutdown: landed" in log and "shutdown: disarmed" in log, log[-1500:]
            assert not (default_cache_dir() / "mavsdk-tmp" / str(pids[name])).exists()
    finally:
        swarm.stop()

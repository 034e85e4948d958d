"""The whole simulated swarm through MAVSDK offboard attitude-rate mode (issue: MAVSDK path)."""

from __future__ import annotations

import json
import os
import signal

import pytest

from formation.metrics import THRESHOLD_DEG
from formation.spec import load_formation, resolve_formation
from tests.conftest import free_port
from tests.swarm_observer import SwarmProcess, Watcher

pytestmark = pytest.mark.slow
SPEC = load_formation(resolve_formation("fig4-3"))


def test_three_agents_through_mavsdk_converge_within_15s(tmp_path):
    base = 20000 + free_port() % 20000
    swarm = SwarmProcess(tmp_path, free_port(), "--agents", "3", "--duration", "60",
                         "--vehicle", "mavsdk", "--mavlink-base-port", str(base))
    watcher = None
    try:
        swarm.pids()
        watcher = Watcher(swarm.endpoint, SPEC)
        watcher.wait_until(watcher.all_flying, 120, "every agent flying (after take-off)")
        watcher.wait_until(lambda: watcher.error_deg() <= THRESHOLD_DEG, 15, "mean error <= 5 deg")
        os.kill(swarm.proc.pid, signal.SIGTERM)
        swarm.proc.wait(15)
        report = json.loads(swarm.report.read_text())
        assert report["vehicle"] == "mavsdk"
        assert report["mavsdk_latency_ms_p50"] is not None
        assert 0.0 < report["mavsdk_latency_ms_p50"] < 50.0
        assert report["failsafes"] == 0 or report["failsafes"] is None
    finally:
        if watcher:
            watcher.close()
        swarm.stop()

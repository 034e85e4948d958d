"""--realtime-priority: SCHED_FIFO for a process, its threads and the processes it started,
a clear error without the permission, and a swarm whose launcher and children (and their
Zenoh threads) run under it once their loops run."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from formation.metrics import THRESHOLD_DEG
from formation.spec import load_formation, resolve_formation
from launcher.swarm import realtime_priority_problem
from tests.conftest import free_port
from tests.swarm_observer import flying_swarm
from transport.lifecycle import (
    RealtimePriorityError,
    can_use_realtime_priority,
    use_realtime_priority,
)

pytestmark = [pytest.mark.serial]
FORMATION = Path(sys.executable).with_name("formation")
needs_sched_fifo = pytest.mark.skipif(can_use_realtime_priority(12) is not None,
                                      reason="this user may not use SCHED_FIFO")


def _on_a_thread(work) -> dict:
    seen: dict = {}

    def run() -> None:
        try:
            work(seen)
        except Exception as exc:  # noqa: BLE001 - reported to the test
            seen["error"] = exc

    thread = threading.Thread(target=run)
    thread.start()
    thread.join()
    return seen


@needs_sched_fifo
def test_every_thread_of_a_process_and_those_it_starts_later_run_under_sched_fifo():
    script = """
import json, os, threading
from transport.lifecycle import use_realtime_priority
ready, done = threading.Event(), threading.Event()
early = threading.Thread(target=lambda: (ready.set(), done.wait()))
early.start(); ready.wait()
use_realtime_priority(9)
late = threading.Thread(target=done.wait); late.start()
policies = {(os.sched_getscheduler(int(t)), os.sched_getparam(int(t)).sched_priority)
            for t in os.listdir("/proc/self/task")}
threads = len(os.listdir("/proc/self/task"))
done.set(); print(json.dumps({"policies": sorted(policies), "threads": threads}))
"""
    out = json.loads(subprocess.run([sys.executable, "-c", script], capture_output=True,
                                    text=True, timeout=60, check=True).stdout)
    assert out["policies"] == [[os.SCHED_FIFO, 9]]
    assert out["threads"] >= 3  # the main thread, one started before and one after


@needs_sched_fifo
def test_the_processes_it_started_follow_and_reset_on_fork_starts_later_ones_normal():
    script = """
import json, os, subprocess, sys
from transport.lifecycle import use_realtime_priority
earlier = subprocess.Popen([sys.executable, "-c", "import time; time.sleep(30)"])
use_realtime_priority(9, reset_on_fork=True)
later = subprocess.run([sys.executable, "-c", "import os; print(os.sched_getscheduler(0))"],
                       capture_output=True, text=True, check=True).stdout.strip()
mask = ~os.SCHED_RESET_ON_FORK
print(json.dumps({"earlier": os.sched_getscheduler(earlier.pid) & mask, "later": int(later),
                  "own": os.sched_getscheduler(0) & mask}))
earlier.kill()
"""
    out = json.loads(subprocess.run([sys.executable, "-c", script], capture_output=True,
                                    text=True, timeout=60, check=True).stdout)
    assert out == {"earlier": os.SCHED_FIFO, "later": os.SCHED_OTHER, "own": os.SCHED_FIFO}


def test_zero_changes_nothing_and_a_bad_priority_is_refused():
    def work(seen: dict) -> None:
        use_realtime_priority(0)
        seen["policy"] = os.sched_getscheduler(0)

    seen = _on_a_thread(work)
    assert seen["policy"] == os.SCHED_OTHER
    with pytest.raises(RealtimePriorityError, match="expected 0 .off. or 1-99"):
        use_realtime_priority(100)
    assert "1-98" in (realtime_priority_problem(99) or "")
    assert realtime_priority_problem(0) is None


@pytest.mark.skipif(os.geteuid() != 0 or shutil.which("setpriv") is None,
                    reason="needs root and setpriv to drop CAP_SYS_NICE")
@pytest.mark.parametrize("command", [["agent", "--id", "0", "--vehicle", "zenoh"],
                                     ["swarm", "--agents", "3", "--vehicle", "zenoh"]])
def test_without_the_permission_the_command_exits_2_and_says_why(command):
    done = subprocess.run(
        ["setpriv", "--inh-caps=-sys_nice", "--bounding-set=-sys_nice", str(FORMATION),
         *command, "--realtime-priority", "10"],
        capture_output=True, text=True, timeout=60)
    assert done.returncode == 2, done.stderr
    assert "SCHED_FIFO needs root or CAP_SYS_NICE" in done.stderr


def _wait_until_fifo(pid: int, timeout_s: float = 10.0) -> None:
    deadline = time.monotonic() + timeout_s
    while os.sched_getscheduler(pid) != os.SCHED_FIFO and time.monotonic() < deadline:
        time.sleep(0.1)


@needs_sched_fifo
def test_a_swarm_flies_with_its_processes_under_sched_fifo(tmp_path):
    spec = load_formation(resolve_formation("fig4-3"))
    args = ("--agents", "3", "--duration", "60", "--vehicle", "zenoh",
            "--realtime-priority", "10")
    with flying_swarm(tmp_path, spec, *args, port=free_port()) as (swarm, watcher):
        pids = swarm.pids()
        _wait_until_fifo(pids["gs"])  # the launcher raises them, the gs last, once all fly
        launcher = swarm.proc.pid  # its router, observer and probe at the agents' priority
        assert os.sched_getscheduler(launcher) == os.SCHED_FIFO | os.SCHED_RESET_ON_FORK
        assert os.sched_getparam(launcher).sched_priority == 10
        for name, pid in pids.items():
            wanted = 11 if name == "sim" else 10
            assert os.sched_getscheduler(pid) == os.SCHED_FIFO, name
            assert os.sched_getparam(pid).sched_priority == wanted, name
        agent_threads = [int(t) for t in os.listdir(f"/proc/{pids['agent-0']}/task")]
        assert len(agent_threads) > 3  # Zenoh's runtime threads among them
        assert {os.sched_getscheduler(t) for t in agent_threads} == {os.SCHED_FIFO}
        watcher.wait_until(lambda: watcher.error_deg() <= THRESHOLD_DEG, 20,
                           "mean error <= 5 deg")

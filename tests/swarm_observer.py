"""Test helpers: run `formation swarm` as a real subprocess and watch it over real Zenoh."""

from __future__ import annotations

import contextlib
import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np

from formation.metrics import error_to_angle_deg, frame_error
from formation.spec import FormationSpec
from launcher.report import SwarmReport
from protocol import keys
from protocol import messages as m
from transport.session import open_bus


class SwarmProcess:
    """`formation swarm` in its own process group; `stop()` kills whatever is left."""

    def __init__(self, tmp: Path, port: int, *args: str) -> None:
        self.port = port
        self.log_dir = tmp / "logs"
        self.report = tmp / "report.json"
        self.endpoint = f"tcp/127.0.0.1:{port}"
        self.out = open(tmp / "swarm.out", "w")  # noqa: SIM115
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "launcher", "swarm", "--zenoh-listen", self.endpoint,
             "--log-dir", str(self.log_dir), "--report", str(self.report), *args],
            stdout=self.out, stderr=subprocess.STDOUT, start_new_session=True)

    def pids(self, timeout_s: float = 60.0) -> dict[str, int]:
        path = self.log_dir / "pids.json"
        deadline = time.monotonic() + timeout_s
        while not path.exists():
            assert time.monotonic() < deadline, "the swarm did not start its children"
            time.sleep(0.1)
        time.sleep(0.1)
        return json.loads(path.read_text())

    def log(self, name: str) -> str:
        return (self.log_dir / f"{name}.log").read_text()

    def stop(self) -> None:
        for pid in [self.proc.pid, *self.pids(0.1).values()] if (
                self.log_dir / "pids.json").exists() else [self.proc.pid]:
            try:
                os.killpg(pid, signal.SIGKILL)
            except (ProcessLookupError, PermissionError):
                pass
        self.proc.wait(10)
        self.out.close()


def pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    try:  # a zombie is dead
        with open(f"/proc/{pid}/stat") as f:
            return f.read().split()[2] != "Z"
    except FileNotFoundError:
        return False


class Watcher:
    """A test's own session on the swarm: mocap error, agent statuses, liveliness."""

    def __init__(self, endpoint: str, spec: FormationSpec, swarm: str = "default") -> None:
        self.bus = open_bus(swarm, "test", connect=[endpoint])
        self.spec = spec
        self.desired = spec.desired_bearings()
        self.errors: list[tuple[float, float]] = []
        self.statuses: dict[int, m.AgentStatus] = {}
        self.alive: set[int] = set()
        self.lock = threading.Lock()
        self.bus.subscribe(keys.sim_mocap(swarm), m.MocapFrame, self._mocap)
        self.bus.subscribe(keys.expr(swarm, keys.Kind.AGENT_STATUS), m.AgentStatus,
                           self._status)
        self.bus.watch_liveliness(keys.expr(swarm, keys.Kind.AGENT_ALIVE),
                                  lambda k: self.alive.add(keys.agent_id_in_key(k)),
                                  lambda k: self.alive.discard(keys.agent_id_in_key(k)))

    def _mocap(self, msg: m.MocapFrame, _key: str) -> None:
        error = frame_error(msg.ids, msg.positions, msg.yaws, self.spec.ids, self.spec.edges,
                            self.desired)
        if error is None:
            return
        with self.lock:
            self.errors.append((time.monotonic(), error))

    def _status(self, msg: m.AgentStatus, _key: str) -> None:
        with self.lock:
            self.statuses[msg.agent_id] = msg

    def error_deg(self) -> float:
        """Mean error over the last half second, in degrees (inf if no data)."""
        with self.lock:
            recent = [e for t, e in self.errors if t > time.monotonic() - 0.5]
        return float(error_to_angle_deg(float(np.mean(recent)))) if recent else float("inf")

    def all_flying(self) -> bool:
        with self.lock:
            return len(self.statuses) == self.spec.n and all(
                s.mode == "flying" for s in self.statuses.values())

    def wait_until(self, condition, timeout_s: float, what: str) -> float:
        start = time.monotonic()
        while not condition():
            assert time.monotonic() - start < timeout_s, f"timed out waiting for {what}"
            time.sleep(0.05)
        return time.monotonic() - start

    def close(self) -> None:
        self.bus.close()


def apart_story(report: SwarmReport) -> str:
    """Why a flight that should keep its vehicles apart did not: its contacts, crashes, its
    closest approach and every warning its processes logged (a CI failure says what
    happened)."""
    warnings = [line for log in sorted(Path(report.logs).glob("*.log"))
                for line in log.read_text(errors="replace").splitlines()
                if " WARNING " in line or " ERROR " in line] if report.logs else []
    return "\n".join([f"collisions {report.collisions}, crashed {report.crashed}, closest "
                      f"approach {report.closest_approach}", *warnings[-40:]])


@contextlib.contextmanager
def flying_swarm(tmp: Path, spec: FormationSpec, *args: str, port: int,
                 flying_within_s: float = 90.0) -> Iterator[tuple[SwarmProcess, Watcher]]:
    """`formation swarm ARGS` started, watched until every agent reports `flying`; on exit
    the watcher's session is closed and whatever is left of the swarm is killed."""
    swarm = SwarmProcess(tmp, port, *args)
    watcher = None
    try:
        swarm.pids()
        watcher = Watcher(swarm.endpoint, spec)
        watcher.wait_until(watcher.all_flying, flying_within_s, "every agent flying")
        yield swarm, watcher
    finally:
        if watcher:
            watcher.close()
        swarm.stop()

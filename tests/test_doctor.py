"""`formation doctor` against a local simulated swarm (router, sim with PX4-compatible
endpoints, gs: the deployment's router + clients), and failing fast, with a clear line, when
the router or the vehicle link is missing."""

from __future__ import annotations

import signal
import subprocess
import time
from pathlib import Path

import pytest

from launcher.doctor import FAIL, PASS, check_nmpc, with_timeout
from tests.conftest import REPO, free_port

pytestmark = pytest.mark.serial

FORMATION_BIN = str(REPO / ".venv" / "bin" / "formation")


def client_config(tmp_path: Path, port: int) -> Path:
    path = tmp_path / "client.json5"
    endpoint = f"tcp/127.0.0.1:{port}"
    path.write_text('{ mode: "client", connect: { endpoints: ["' + endpoint + '"], retry: '
                    '{ period_init_ms: 100, period_max_ms: 300, period_increase_factor: 1.5 } },'
                    ' scouting: { multicast: { enabled: false }, gossip: { enabled: false } } }')
    return path


def row(out: str, name: str) -> str:
    lines = [line for line in out.splitlines() if f"│ {name} " in line]
    assert lines, f"no {name!r} row in\n{out}"
    return lines[0]


def doctor(*args: str, timeout_s: float = 90) -> tuple[int, str, float]:
    start = time.monotonic()
    result = subprocess.run([FORMATION_BIN, "doctor", *args], cwd=REPO, capture_output=True,
                            text=True, timeout=timeout_s, env={"COLUMNS": "160", "PATH": ""})
    return result.returncode, result.stdout, time.monotonic() - start


def test_doctor_passes_against_a_local_simulated_swarm(tmp_path):
    port, base, local = free_port(), free_port(), free_port()
    config = client_config(tmp_path, port)
    procs = []
    logs = [(tmp_path / f"{n}.log").open("w") for n in ("router", "sim", "gs")]
    try:
        procs.append(subprocess.Popen([FORMATION_BIN, "router", "--listen",
                                       f"tcp/127.0.0.1:{port}"], stdout=logs[0],
                                      stderr=subprocess.STDOUT))
        time.sleep(1.0)
        procs.append(subprocess.Popen(
            [FORMATION_BIN, "sim", "--formation", "triangle", "--zenoh-config", str(config),
             "--mavlink", "--mavlink-base-port", str(base), "--mavlink-local-base-port",
             str(local)], stdout=logs[1], stderr=subprocess.STDOUT))
        procs.append(subprocess.Popen(
            [FORMATION_BIN, "gs", "--formation", "triangle", "--zenoh-config", str(config)],
            stdout=logs[2], stderr=subprocess.STDOUT))
        time.sleep(3.0)
        # vehicle 0's endpoint sends to base + 0: no agent holds it, the doctor takes it
        code, out, _ = doctor("--zenoh-config", str(config), "--mavsdk-url",
                              f"udpin://127.0.0.1:{base}", "--id", "0", "--timeout", "5",
                              "--no-nmpc", "--bearing-rate", "8", "--max-clock-offset-ms", "50")
    finally:
        for proc in reversed(procs):
            proc.send_signal(signal.SIGINT)
        for proc in reversed(procs):
            try:
                proc.wait(10)
            except subprocess.TimeoutExpired:
                proc.kill()
    for name in ("zenoh session", "router reachable", "gs alive", "sim/mocap alive",
                 "clock offset to gs", "bearings rate", "mavsdk link", "vehicle state",
                 "param MPC_THR_HOVER", "param COM_OF_LOSS_T"):
        assert PASS in row(out, name), out
    assert "disarmed" in row(out, "vehicle state")
    assert code == 0, out


def test_doctor_fails_fast_without_router_or_vehicle(tmp_path):
    dead_zenoh, dead_udp = free_port(), free_port()
    code, out, elapsed = doctor("--zenoh-connect", f"tcp/127.0.0.1:{dead_zenoh}",
                                "--mavsdk-url", f"udpin://127.0.0.1:{dead_udp}",
                                "--timeout", "2", "--no-nmpc")
    assert code == 1
    assert FAIL in row(out, "router reachable") and f"{dead_zenoh}" in row(out,
                                                                             "router reachable")
    assert FAIL in row(out, "mavsdk link") and "no autopilot" in row(out, "mavsdk link")
    assert "doctor: " in out and "failed" in out.splitlines()[-1]
    assert elapsed < 25, f"took {elapsed:.1f} s"
    # client mode (the deployment's): the session itself cannot open
    code, out, elapsed = doctor("--zenoh-config", str(client_config(tmp_path, dead_zenoh)),
                                "--timeout", "2", "--no-nmpc")
    assert code == 1 and FAIL in row(out, "zenoh session") and elapsed < 20


def test_with_timeout_gives_up_on_a_hung_call():
    start = time.monotonic()
    done, value, error = with_timeout(lambda: time.sleep(30), 0.3)
    assert not done and value is None and "0.3 s" in error
    assert time.monotonic() - start < 1.0


def test_nmpc_check_builds_and_reports_the_solve_time_fraction():
    build, solve = check_nmpc(samples=8)
    assert build.status == PASS
    assert "% of the 20 ms period" in solve.detail

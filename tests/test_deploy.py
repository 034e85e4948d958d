"""Plain (non-TLS) Zenoh configs across processes, shipped deploy/ files, systemd units."""

from __future__ import annotations

import json
import shutil
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest
import zenoh

from agent.vehicle_config import AgentConfig, load_agent_config
from formation.errors import ConfigError
from tests.conftest import free_port
from tests.processes import spawn, wait_line
from transport.zenoh_config import (
    LEASE_MS,
    client_config,
    client_settings,
    load_zenoh_config,
    peer_settings,
    router_config,
)

pytestmark = pytest.mark.serial

REPO = Path(__file__).resolve().parents[1]
ZENOH_FILES = sorted((REPO / "deploy/zenoh").glob("*.json5"))
VEHICLE_FILES = sorted((REPO / "deploy/vehicles").glob("*.toml"))
UNIT_FILES = sorted((REPO / "deploy/systemd").glob("*.service"))

PEER = r"""
import json, sys, time, zenoh
spec = json.loads(sys.argv[1])
session = zenoh.open(zenoh.Config.from_json5(json.dumps(spec["config"])))
if spec["action"] == "sub":
    got = []
    sub = session.declare_subscriber(spec["key"], lambda s: got.append(s.payload.to_string()))
    print("ready", flush=True)
    deadline = time.monotonic() + 5.0
    while not got and time.monotonic() < deadline:
        time.sleep(0.01)
    sub.undeclare()
    print(json.dumps({"received": got[:1]}), flush=True)
elif spec["action"] == "pub":
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline:  # the test kills it earlier
        session.put(spec["key"], "hello")
        time.sleep(0.02)
elif spec["action"] == "token":
    token = session.liveliness().declare_token(spec["key"])
    print("ready", flush=True)
    time.sleep(30)
session.close()
"""

ROUTER = r"""
import sys
from transport.zenoh_config import run_router
run_router([sys.argv[1]])
"""




# --- cross-process behaviour ------------------------------------------------------------

def test_peer_config_connects_two_processes() -> None:
    port = free_port()
    key = "formation/default/agent/0/yaw"
    listener = peer_settings([f"tcp/127.0.0.1:{port}"], [])
    dialer = peer_settings(["tcp/127.0.0.1:0"], [f"tcp/127.0.0.1:{port}"])
    sub = spawn(PEER, json.dumps({"config": listener, "action": "sub", "key": key}))
    wait_line(sub, "ready")
    pub = spawn(PEER, json.dumps({"config": dialer, "action": "pub", "key": key}))
    try:
        out, err = sub.communicate(timeout=15)
        assert json.loads(out.splitlines()[-1]) == {"received": ["hello"]}, err
    finally:
        pub.kill()
        pub.wait()


def test_client_resumes_after_router_restart_within_5s() -> None:
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    spawned_at = time.monotonic()
    router = spawn(ROUTER, endpoint)
    wait_line(router, "router listening")
    startup_s = time.monotonic() - spawned_at
    sub_session = zenoh.open(client_config([endpoint]))
    pub_session = zenoh.open(client_config([endpoint]))
    received: list[float] = []
    sub = sub_session.declare_subscriber("formation/default/gs/heartbeat",
                                         lambda _s: received.append(time.monotonic()))
    stop = threading.Event()

    def publish() -> None:
        while not stop.is_set():
            pub_session.put("formation/default/gs/heartbeat", b"beat")
            time.sleep(0.01)

    publisher = threading.Thread(target=publish, daemon=True)
    publisher.start()
    try:
        time.sleep(0.5)
        assert received, "no message before the restart"
        router.send_signal(signal.SIGTERM)
        assert router.wait(timeout=5) == 0, "router did not exit cleanly on SIGTERM"
        time.sleep(0.5)
        received.clear()
        restarted_at = time.monotonic()
        router = spawn(ROUTER, endpoint)
        deadline = restarted_at + 10.0
        while not received and time.monotonic() < deadline:
            time.sleep(0.005)
        assert received, "client sessions did not resume within 10 s"
        resume_s = received[0] - restarted_at
        print(f"\nrouter restart: clients resumed {resume_s:.3f} s after the new router process "
              f"was spawned (the first router took {startup_s:.3f} s until zenoh.open returned)")
        assert resume_s < 5.0
    finally:
        stop.set()
        publisher.join()
        sub.undeclare()
        sub_session.close()
        pub_session.close()
        router.terminate()
        router.wait(timeout=5)


def test_hung_process_is_dropped_after_the_lease() -> None:
    port = free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    watcher = zenoh.open(router_config([endpoint]))
    key = "formation/default/agent/0/alive"
    holder = spawn(PEER, json.dumps({"config": client_settings([endpoint]),
                                     "action": "token", "key": key}))
    try:
        wait_line(holder, "ready")
        time.sleep(0.3)
        assert list(watcher.liveliness().get(key, timeout=2.0)), "token not seen"
        gone: list[float] = []
        sub = watcher.liveliness().declare_subscriber(
            key, lambda s: gone.append(time.monotonic())
            if s.kind == zenoh.SampleKind.DELETE else None)
        holder.send_signal(signal.SIGSTOP)
        stopped_at = time.monotonic()
        deadline = stopped_at + 3 * LEASE_MS / 1000
        while not gone and time.monotonic() < deadline:
            time.sleep(0.01)
        assert gone, "the hung holder's token outlived 3 leases"
        print(f"\nhung process dropped after {gone[0] - stopped_at:.2f} s (lease {LEASE_MS} ms)")
        sub.undeclare()
    finally:
        holder.send_signal(signal.SIGCONT)
        holder.kill()
        holder.wait()
        watcher.close()


# --- shipped files ----------------------------------------------------------------------

@pytest.mark.parametrize("path", ZENOH_FILES, ids=lambda p: p.name)
def test_shipped_zenoh_config_loads(path: Path) -> None:
    config = zenoh.Config.from_file(str(path))
    assert json.loads(config.get_json("scouting/multicast/enabled")) is False
    assert json.loads(config.get_json("transport/link/tx/lease")) == LEASE_MS
    load_zenoh_config(path)


def test_shipped_zenoh_configs_are_all_present() -> None:
    names = {p.name for p in ZENOH_FILES}
    assert names >= {"router.json5", "vehicle-client.json5", "peer-subnet.json5",
                     "router-secure.json5", "vehicle-client-secure.json5",
                     "groundstation-client-secure.json5", "simulator-client-secure.json5"}


def test_bad_json5_error_names_file_and_field(tmp_path: Path) -> None:
    bad = tmp_path / "bad.json5"
    bad.write_text('{ mode: "client",\n  connect: { endpoints: [], retryy: {} } }\n')
    with pytest.raises(ConfigError) as err:
        load_zenoh_config(bad)
    assert err.value.path == str(bad) and err.value.field == "retryy"
    assert "line 2" in str(err.value)
    bad.write_text('{ mode: "client", connect: { endpoints: ["tcp/127.0.0.1:1"] }\n')
    with pytest.raises(ConfigError, match="bad.json5"):
        load_zenoh_config(bad)
    with pytest.raises(ConfigError, match="cannot read"):
        load_zenoh_config(tmp_path / "missing.json5")


@pytest.mark.parametrize("path", VEHICLE_FILES, ids=lambda p: p.name)
def test_shipped_vehicle_config_loads(path: Path) -> None:
    config = load_agent_config(path)
    assert isinstance(config, AgentConfig)
    assert path.name == f"agent-{config.id}.toml"
    assert config.controller.kind in ("mpc", "rigidity")
    assert config.limits.min_thrust is not None and config.limits.max_thrust is not None
    assert 0 < config.limits.min_thrust < config.limits.max_thrust <= 1


def test_vehicle_configs_are_shipped() -> None:
    assert len(VEHICLE_FILES) >= 3


GOOD = """id = 2
swarm = "default"
mavsdk_url = "udpin://0.0.0.0:14542"
[controller]
kind = "mpc"
[limits]
max_thrust = 0.7
"""


@pytest.mark.parametrize(("edit", "field"), [
    (lambda t: t.replace("id = 2\n", ""), "id"),
    (lambda t: t.replace('"udpin://0.0.0.0:14542"', '"com3"'), "mavsdk_url"),
    (lambda t: t.replace("id = 2", 'id = "two"'), "id"),
    (lambda t: t.replace('kind = "mpc"', 'kind = "pid"'), "controller.kind"),
    (lambda t: t.replace("max_thrust = 0.7", "max_thrust = 1.3"), "limits.max_thrust"),
    (lambda t: t + "max_yaw_rate_rad_s = -1.0\n", "limits.max_yaw_rate_rad_s"),
    (lambda t: t.replace('swarm = "default"', 'swarm = "a/b"'), "swarm"),
    (lambda t: "takeof_height_m = 1.0\n" + t, "takeof_height_m"),
    (lambda t: t + "[limits.extra]\n", "limits.extra"),
    (lambda t: t + "[limits\n", "<toml>"),
])
def test_bad_agent_config_names_file_and_field(tmp_path: Path, edit, field: str) -> None:
    path = tmp_path / "agent-2.toml"
    path.write_text(GOOD)
    assert load_agent_config(path).limits.max_thrust == 0.7
    path.write_text(edit(GOOD))
    with pytest.raises(ConfigError) as err:
        load_agent_config(path)
    assert err.value.path == str(path)
    assert err.value.field == field, str(err.value)


def test_agent_config_resolves_relative_zenoh_path(tmp_path: Path) -> None:
    path = tmp_path / "agent-2.toml"
    path.write_text('zenoh_config = "zenoh/vehicle.json5"\n' + GOOD)
    assert load_agent_config(path).zenoh_config == tmp_path / "zenoh/vehicle.json5"


@pytest.mark.skipif(shutil.which("systemd-analyze") is None,
                    reason="systemd-analyze is absent: cannot verify the units")
def test_systemd_units_verify(tmp_path: Path) -> None:
    # verify checks that ExecStart exists: point it at this venv's `formation`
    formation = Path(sys.executable).with_name("formation")
    assert len(UNIT_FILES) == 4
    for unit in UNIT_FILES:
        text = unit.read_text()
        assert "Restart=on-failure" in text and "StandardOutput=journal" in text
        target = tmp_path / unit.name
        target.write_text(text.replace("/opt/formation/.venv/bin/formation", str(formation)))
    (tmp_path / "formation-agent@0.service").write_text(
        (tmp_path / "formation-agent@.service").read_text())
    units = sorted(str(p) for p in tmp_path.glob("*.service"))
    result = subprocess.run(["systemd-analyze", "verify", *units], capture_output=True,
                            text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    assert "SupplementaryGroups=dialout" in (REPO / UNIT_FILES[0]).read_text()


ROUTER_CLI = r"""
import sys, typer
from transport.zenoh_config import router
app = typer.Typer()
app.command()(router)
app(sys.argv[1:])
"""


def test_router_command_runs_a_shipped_file_and_exits_cleanly_on_sigint() -> None:
    port = free_port()
    proc = subprocess.Popen([sys.executable, "-c", ROUTER_CLI, "--zenoh-config",
                             str(REPO / "deploy/zenoh/router.json5"),
                             "--listen", f"tcp/127.0.0.1:{port}"],
                            cwd=REPO, text=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        wait_line(proc, "router listening")
        with zenoh.open(client_config([f"tcp/127.0.0.1:{port}"])) as session:
            assert str(session.zid())
    finally:
        proc.send_signal(signal.SIGINT)
        assert proc.wait(timeout=5) == 0, proc.stderr.read() if proc.stderr else ""


def test_router_command_reports_a_bad_file(tmp_path: Path) -> None:
    bad = tmp_path / "router.json5"
    bad.write_text('{ mode: "router", listen: { endpoints: ["tcp/127.0.0.1:0"], x: 1 } }')
    result = subprocess.run([sys.executable, "-c", ROUTER_CLI, "--zenoh-config", str(bad)],
                            cwd=REPO, text=True, capture_output=True, timeout=30)
    assert result.returncode == 2
    assert str(bad) in result.stderr and "'x'" in result.stderr

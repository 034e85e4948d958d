"""TLS + mutual authentication + access control on loopback, one OS process per identity.

A secure router (CN=router) runs in its own process; each client runs in its own process
with the certificate of one identity. Denied publications return normally at the sender,
so every check is made on the receiving side.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
import zenoh

from launcher.deploy_config import (
    access_control,
    make_test_certificates,
    secure_settings,
)
from tests.conftest import free_port
from tests.processes import spawn, wait_line
from transport.zenoh_config import load_zenoh_config

REPO = Path(__file__).resolve().parents[1]
pytestmark = [pytest.mark.serial,
              pytest.mark.skipif(shutil.which("openssl") is None, reason="openssl is absent")]

CHILD = r"""
import json, sys, time, zenoh
spec = json.loads(sys.argv[1])
try:
    session = zenoh.open(zenoh.Config.from_json5(json.dumps(spec["config"])))
except zenoh.ZError as exc:
    print(json.dumps({"open_failed": str(exc)[:200]}), flush=True)
    sys.exit(3)
if spec["action"] == "sub":
    got = []
    sub = session.declare_subscriber(spec["key"], lambda s: got.append(str(s.key_expr)))
    time.sleep(0.3)
    print("ready", flush=True)
    deadline = time.monotonic() + spec["timeout_s"]
    while time.monotonic() < deadline and spec["until"] not in got:
        time.sleep(0.02)
    time.sleep(spec.get("grace_s", 0.2))
    sub.undeclare()
    print(json.dumps({"received": got}), flush=True)
elif spec["action"] == "pub":
    for key in spec["keys"]:
        session.put(key, b"payload")
        time.sleep(0.01)
    time.sleep(0.2)
    print(json.dumps({"sent": spec["keys"]}), flush=True)
session.close()
"""

ROUTER = r"""
import sys, zenoh
from transport.zenoh_config import serve_router
serve_router(zenoh.Config.from_json5(sys.argv[1]))
"""




def last_json(proc: subprocess.Popen[str], timeout_s: float = 15.0) -> dict:
    out, err = proc.communicate(timeout=timeout_s)
    lines = [line for line in out.splitlines() if line.startswith("{")]
    assert lines, f"child printed no result; stderr: {err}"
    return json.loads(lines[-1])


@pytest.fixture(scope="module")
def certs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = make_test_certificates(tmp_path_factory.mktemp("security"), 2)
    rogue = out / "rogue"
    rogue.mkdir()
    # self-signed, claims to be the ground station, not signed by the CA
    subprocess.run(["openssl", "req", "-x509", "-newkey", "ec", "-pkeyopt",
                    "ec_paramgen_curve:prime256v1", "-nodes", "-keyout", str(rogue / "k.tmp"),
                    "-out", str(rogue / "groundstation.pem"), "-days", "2",
                    "-subj", "/CN=groundstation",
                    "-addext", "subjectAltName=DNS:localhost,IP:127.0.0.1"],
                   check=True, capture_output=True)
    subprocess.run(["openssl", "pkcs8", "-topk8", "-nocrypt", "-in", str(rogue / "k.tmp"),
                    "-out", str(rogue / "groundstation.key")], check=True, capture_output=True)
    shutil.copy(out / "ca.pem", rogue / "ca.pem")
    return out


@pytest.fixture(scope="module")
def router_port(certs: Path) -> Iterator[int]:
    port = free_port()
    settings = secure_settings("router", None, certs, port=port)
    proc = spawn(ROUTER, json.dumps(settings))
    try:
        wait_line(proc, "router listening")
        yield port
    finally:
        proc.terminate()
        proc.wait(timeout=10)


def client(role: str, agent_id: int | None, certs: Path, port: int) -> dict:
    settings = secure_settings(role, agent_id, certs, port=port)
    settings["connect"]["timeout_ms"] = 2000
    settings["connect"]["exit_on_failure"] = True
    return settings


def deliver(sub_cfg: dict, sub_key: str, pub_cfg: dict, keys: list[str], until: str,
            timeout_s: float = 3.0) -> list[str]:
    """Run a subscriber process and a publisher process; the keys the subscriber received."""
    sub = spawn(CHILD, json.dumps({"config": sub_cfg, "action": "sub", "key": sub_key,
                                   "until": until, "timeout_s": timeout_s}))
    wait_line(sub, "ready")
    pub = spawn(CHILD, json.dumps({"config": pub_cfg, "action": "pub", "keys": keys}))
    assert "sent" in last_json(pub), "publisher failed"
    return last_json(sub)["received"]


def test_make_certs_signs_every_identity_with_the_ca(certs: Path) -> None:
    names = ["router", "groundstation", "simulator", "agent-0", "agent-1"]
    for name in names:
        pem = certs / f"{name}.pem"
        subprocess.run(["openssl", "verify", "-CAfile", str(certs / "ca.pem"), str(pem)],
                       check=True, capture_output=True)
        subject = subprocess.run(["openssl", "x509", "-in", str(pem), "-noout", "-subject",
                                  "-ext", "subjectAltName"], check=True, capture_output=True,
                                 text=True).stdout
        assert f"CN = {name}" in subject and "127.0.0.1" in subject and "localhost" in subject
    assert not (certs / "agent-2.pem").exists()


def test_groundstation_publishes_formation_and_agent_receives_it(certs: Path,
                                                                 router_port: int) -> None:
    key = "formation/default/gs/formation"
    got = deliver(client("agent", 1, certs, router_port), "formation/default/gs/**",
                  client("groundstation", None, certs, router_port), [key], until=key)
    assert got == [key]


def test_agent_cannot_publish_formation_or_command_but_can_publish_its_own_keys(
        certs: Path, router_port: int) -> None:
    denied = ["formation/default/gs/formation", "formation/default/gs/command",
              "formation/default/gs/motion", "formation/default/agent/1/yaw",
              "formation/default/sim/1/command", "formation/default/sim/0/state"]
    allowed = ["formation/default/agent/0/yaw", "formation/default/agent/0/status",
               "formation/default/sim/0/command"]
    got = deliver(client("simulator", None, certs, router_port), "formation/**",
                  client("agent", 0, certs, router_port), denied + allowed, until=allowed[-1])
    assert sorted(got) == sorted(allowed)


def test_simulator_publishes_only_under_sim(certs: Path, router_port: int) -> None:
    keys = ["formation/default/agent/0/bearings", "formation/default/gs/heartbeat",
            "formation/default/sim/0/bearings", "formation/default/sim/mocap"]
    got = deliver(client("groundstation", None, certs, router_port), "formation/**",
                  client("simulator", None, certs, router_port), keys, until=keys[-1])
    assert sorted(got) == keys[2:]


def test_subscription_wider_than_formation_receives_nothing(certs: Path,
                                                           router_port: int) -> None:
    key = "formation/default/gs/motion"
    got = deliver(client("agent", 0, certs, router_port), "**",
                  client("groundstation", None, certs, router_port), [key], until=key,
                  timeout_s=1.0)
    assert got == []


def test_ca_signed_certificate_with_unknown_name_gets_nothing(certs: Path,
                                                              router_port: int) -> None:
    # the router's own certificate is valid but "router" is not a member identity
    stranger = client("groundstation", None, certs, router_port)
    stranger["transport"]["link"]["tls"]["connect_certificate"] = str(certs / "router.pem")
    stranger["transport"]["link"]["tls"]["connect_private_key"] = str(certs / "router.key")
    key = "formation/default/gs/command"
    got = deliver(client("simulator", None, certs, router_port), "formation/**", stranger,
                  [key], until=key, timeout_s=1.0)
    assert got == []
    got = deliver(stranger, "formation/**", client("groundstation", None, certs, router_port),
                  [key], until=key, timeout_s=1.0)
    assert got == []


@pytest.mark.parametrize("variant", ["self-signed", "no-client-cert", "plain-tcp"])
def test_process_without_a_valid_certificate_cannot_connect(certs: Path, router_port: int,
                                                            variant: str) -> None:
    settings = client("groundstation", None, certs, router_port)
    if variant == "self-signed":
        settings = client("groundstation", None, certs / "rogue", router_port)
    elif variant == "no-client-cert":
        tls = settings["transport"]["link"]["tls"]
        del tls["connect_certificate"], tls["connect_private_key"]
    else:
        del settings["transport"]["link"]["tls"], settings["transport"]["link"]["protocols"]
        settings["connect"]["endpoints"] = [f"tcp/127.0.0.1:{router_port}"]
    proc = spawn(CHILD, json.dumps({"config": settings, "action": "pub",
                                    "keys": ["formation/default/gs/command"]}))
    result = last_json(proc)
    assert "open_failed" in result, result
    assert proc.returncode == 3


def test_shipped_secure_configs_work_with_test_certificates(certs: Path, tmp_path: Path) -> None:
    """deploy/zenoh/*-secure.json5 with /etc/formation/security moved to the test certs."""
    security = tmp_path / "security"
    shutil.copytree(certs, security, ignore=shutil.ignore_patterns("rogue"))
    shutil.copy(security / "agent-0.pem", security / "vehicle.pem")
    shutil.copy(security / "agent-0.key", security / "vehicle.key")
    port = free_port()
    endpoint = json.dumps([f"tls/127.0.0.1:{port}"])
    router = load_zenoh_config(REPO / "deploy/zenoh/router-secure.json5", security)
    router.insert_json5("listen/endpoints", endpoint)
    sessions = [zenoh.open(router)]
    try:
        def open_client(name: str) -> zenoh.Session:
            config = load_zenoh_config(REPO / f"deploy/zenoh/{name}", security)
            config.insert_json5("connect/endpoints", endpoint)
            sessions.append(zenoh.open(config))
            return sessions[-1]

        gs = open_client("groundstation-client-secure.json5")
        vehicle = open_client("vehicle-client-secure.json5")
        sim = open_client("simulator-client-secure.json5")
        got: list[str] = []
        sim.declare_subscriber("formation/**", lambda s: got.append(str(s.key_expr)))
        time.sleep(0.3)
        vehicle.put("formation/default/gs/formation", b"forged")
        vehicle.put("formation/default/agent/0/status", b"ok")
        gs.put("formation/default/gs/formation", b"ok")
        deadline = time.monotonic() + 3.0
        while len(got) < 2 and time.monotonic() < deadline:
            time.sleep(0.02)
        time.sleep(0.2)
        assert sorted(got) == ["formation/default/agent/0/status",
                               "formation/default/gs/formation"]
    finally:
        for session in reversed(sessions):
            session.close()


def test_shipped_router_acl_matches_generated_acl() -> None:
    shipped = zenoh.Config.from_file(str(REPO / "deploy/zenoh/router-secure.json5"))
    generated = zenoh.Config.from_json5(json.dumps({"access_control": access_control(4)}))
    assert json.loads(shipped.get_json("access_control")) == \
        json.loads(generated.get_json("access_control"))


def test_agent_liveliness_token_only_under_its_own_id(certs: Path, router_port: int) -> None:
    def open_as(role: str, agent_id: int | None) -> zenoh.Session:
        return zenoh.open(zenoh.Config.from_json5(json.dumps(
            secure_settings(role, agent_id, certs, port=router_port))))

    gs, agent = open_as("groundstation", None), open_as("agent", 0)
    try:
        seen: list[str] = []
        watcher = gs.liveliness().declare_subscriber(
            "formation/default/**", lambda s: seen.append(str(s.key_expr)), history=True)
        own = agent.liveliness().declare_token("formation/default/agent/0/alive")
        forged = agent.liveliness().declare_token("formation/default/gs/alive")
        deadline = time.monotonic() + 3.0
        while not seen and time.monotonic() < deadline:
            time.sleep(0.02)
        time.sleep(0.3)
        assert seen == ["formation/default/agent/0/alive"]
        replies = [str(r.ok.key_expr) for r in gs.liveliness().get("formation/default/**",
                                                                   timeout=1.0) if r.ok]
        assert replies == ["formation/default/agent/0/alive"]
        own.undeclare()
        forged.undeclare()
        watcher.undeclare()
    finally:
        agent.close()
        gs.close()

"""`formation swarm --secure DIR`: TLS + mutual authentication + ACL on loopback.

One flight checks that the swarm flies, that a process without a valid certificate cannot
connect, and that an agent's certificate cannot publish a formation or a command: the
forged messages (valid messages, an emergency stop among them) are never applied on the
receiving side.
"""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from launcher.deploy_config import make_test_certificates, secure_settings
from protocol import keys
from protocol import messages as m
from tests.conftest import free_port
from tests.swarm_harness import PYTHON, REPO, Procs, killpg, wait_for
from transport.bus import Bus
from transport.zenoh_config import config_from_settings, open_session

pytestmark = [pytest.mark.serial,
              pytest.mark.skipif(shutil.which("openssl") is None, reason="openssl is absent")]

FORGER = r"""
import json, sys, time
import numpy as np
from launcher.deploy_config import secure_settings
from protocol import keys, messages as m
from transport.bus import Bus
from transport.zenoh_config import config_from_settings, open_session
certs, port, swarm = sys.argv[1], int(sys.argv[2]), sys.argv[3]
bus = Bus(open_session(config_from_settings(secure_settings("agent", 0, certs, port=port))),
          swarm, "gs/forged")
command = bus.publisher(keys.gs_command(swarm), m.Command)
formation = bus.publisher(keys.gs_formation(swarm), m.FormationRef)
own = bus.publisher(keys.agent_status(swarm, 0), m.AgentStatus)
time.sleep(0.5)
for k in range(50):
    command.put(command="emergency_stop", target="all")
    command.put(command="land", target="all")
    formation.put(version=99, name="forged", ids=(0, 1, 2), edges=((0, 1), (1, 0)),
                  desired_bearings=np.array([[0.0, 1.0, 0.0], [0.0, -1.0, 0.0]]),
                  desired_positions=np.zeros((3, 3)), scale=1.0)
    time.sleep(0.02)
print("forged", flush=True)
bus.close()
"""


def test_secure_swarm_flies_and_rejects_forgeries_and_strangers(tmp_path: Path) -> None:
    certs = tmp_path / "certs"  # empty: --secure makes the test certificates
    port = free_port()
    report = tmp_path / "report.json"
    procs = Procs(tmp_path / "logs")
    swarm = procs.spawn("swarm", [
        PYTHON, "-m", "launcher", "swarm", "--agents", "3", "--duration", "14",
        "--swarm", "sec", "--zenoh-listen", f"tcp/127.0.0.1:{port}", "--secure", str(certs),
        "--report", str(report), "--log-dir", str(tmp_path / "swarm")])
    watcher = None
    try:
        assert wait_for(lambda: (certs / "agent-2.pem").exists(), 60.0), procs.log("swarm")
        watcher = Bus(open_retrying(secure_settings("simulator", None, certs, port=port)),
                      "sec", "watcher")
        statuses: dict[int, list[m.AgentStatus]] = {0: [], 1: [], 2: []}
        watcher.subscribe(keys.expr("sec", keys.Kind.AGENT_STATUS), m.AgentStatus,
                          lambda msg, _k: statuses[msg.agent_id].append(msg))
        forged_seen: list[str] = []
        watcher.subscribe(keys.gs_command("sec"), m.Command,
                          lambda msg, _k: forged_seen.append(msg.sender))
        assert wait_for(lambda: all(s and s[-1].mode == "flying" for s in statuses.values()),
                        120.0), procs.log("swarm")[-3000:]
        # a stranger: self-signed certificate / none at all
        denied = [stranger_cannot_connect(tmp_path, port, variant)
                  for variant in ("self-signed", "no-client-cert")]
        # an agent's certificate forging the ground station's formation and commands
        forger = subprocess.run([PYTHON, "-c", FORGER, str(certs), str(port), "sec"],
                                cwd=REPO, capture_output=True, text=True, timeout=60)
        assert "forged" in forger.stdout, forger.stderr[-2000:]
        time.sleep(1.5)
        modes = {i: {s.mode for s in statuses[i][-8:]} for i in statuses}
        assert wait_for(lambda: swarm.poll() is not None, 90.0)
        result = json.loads(report.read_text())
    finally:
        if watcher is not None:
            watcher.close()
        killpg(swarm)
        procs.close()
    print(f"secure swarm: final error {result['final_error_deg']:.2f} deg, modes after "
          f"forgery {modes}, strangers {denied}, gs commands seen from {set(forged_seen)}")
    assert all(denied)
    assert "gs/forged" not in forged_seen  # the router dropped them: never delivered
    assert all(mode_set == {"flying"} for mode_set in modes.values()), modes
    assert all(a["mode"] == "flying" for a in result["per_agent"].values())
    assert result["final_error_deg"] is not None and np.isfinite(result["final_error_deg"])


def open_retrying(settings: dict, timeout_s: float = 60.0):
    """The launcher opens its router after writing the certificates: retry until it is up."""
    deadline = time.monotonic() + timeout_s
    while True:
        try:
            return open_session(config_from_settings(settings))
        except RuntimeError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.5)


def stranger_cannot_connect(tmp: Path, port: int, variant: str) -> bool:
    settings = secure_settings("groundstation", None, tmp / "certs", port=port)
    tls = settings["transport"]["link"]["tls"]
    if variant == "self-signed":
        rogue = tmp / "rogue"
        rogue.mkdir(exist_ok=True)
        make_test_certificates(rogue, 0)  # a different CA: signed, but not by ours
        tls["connect_certificate"] = str(rogue / "groundstation.pem")
        tls["connect_private_key"] = str(rogue / "groundstation.key")
    else:
        del tls["connect_certificate"], tls["connect_private_key"]
    settings["connect"]["timeout_ms"] = 2000
    settings["connect"]["exit_on_failure"] = True
    code = ("import sys, zenoh\n"
            "try:\n    zenoh.open(zenoh.Config.from_json5(sys.argv[1]))\n"
            "except zenoh.ZError:\n    sys.exit(3)\n")
    result = subprocess.run([sys.executable, "-c", code, json.dumps(settings)],
                            capture_output=True, timeout=30)
    return result.returncode == 3

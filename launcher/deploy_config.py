"""Deployment material: secure (TLS + ACL) Zenoh configs and test certificates (a vehicle's
agent TOML is read by agent/vehicle_config.py).

Identities are certificate common names: "router", "groundstation", "simulator" and
"agent-<id>". The router enforces who may write where (see docs/security.md):

    groundstation   formation/*/gs/**
    simulator       formation/*/sim/**
    agent-<id>      formation/*/agent/<id>/**  and  formation/*/sim/<id>/command

Every known identity may read (subscribe, query, receive) formation/**; anything else is
denied, including subscriptions wider than formation/**.
"""

from __future__ import annotations

import subprocess
from pathlib import Path
from typing import Any

import zenoh

from transport.zenoh_config import CONNECT_RETRY, base_settings, config_from_settings

REPO_ROOT = Path(__file__).resolve().parents[1]
MAKE_CERTS = REPO_ROOT / "deploy" / "security" / "make-certs.sh"
ROLES = ("router", "groundstation", "simulator", "agent")

WRITE_MESSAGES = ["put", "delete", "liveliness_token", "declare_queryable", "reply"]
READ_MESSAGES = ["declare_subscriber", "declare_liveliness_subscriber", "query",
                 "liveliness_query"]
READ_SCOPE = ["formation/**"]


# --- certificates -------------------------------------------------------------------------

def make_test_certificates(out_dir: str | Path, n_agents: int) -> Path:
    """Run deploy/security/make-certs.sh: a test CA plus one certificate per identity."""
    if n_agents < 0:
        raise ValueError(f"n_agents must be >= 0, got {n_agents}")
    if not MAKE_CERTS.exists():
        raise FileNotFoundError(f"{MAKE_CERTS} not found (run from a source checkout)")
    out = Path(out_dir)
    result = subprocess.run(["bash", str(MAKE_CERTS), str(out), str(n_agents)],
                            capture_output=True, text=True, check=False)
    if result.returncode != 0:
        raise RuntimeError(f"make-certs.sh failed ({result.returncode}): {result.stderr.strip()}")
    return out


def identity(role: str, agent_id: int | None = None) -> str:
    """The certificate common name of a process: 'groundstation', 'agent-3', ..."""
    if role not in ROLES:
        raise ValueError(f"unknown role {role!r}, expected one of {', '.join(ROLES)}")
    if role == "agent":
        if agent_id is None or agent_id < 0:
            raise ValueError("role 'agent' needs a non-negative agent_id")
        return f"agent-{agent_id}"
    return role


# --- access control -----------------------------------------------------------------------

def write_scope(role: str, agent_id: int | None = None) -> list[str]:
    """The key expressions an identity may publish on (and declare tokens/queryables on)."""
    name = identity(role, agent_id)
    if role == "groundstation":
        return ["formation/*/gs/**"]
    if role == "simulator":
        return ["formation/*/sim/**"]
    if role == "agent":
        return [f"formation/*/agent/{agent_id}/**", f"formation/*/sim/{agent_id}/command"]
    raise ValueError(f"{name} publishes nothing")


def access_control(n_agents: int) -> dict[str, Any]:
    """The router's access_control block for a swarm of agents 0..n_agents-1."""
    writers: list[tuple[str, int | None]] = [("groundstation", None), ("simulator", None)]
    writers += [("agent", i) for i in range(n_agents)]
    names = [identity(role, i) for role, i in writers]
    rules: list[dict[str, Any]] = [
        {"id": "receive", "permission": "allow", "flows": ["egress"],
         "messages": WRITE_MESSAGES + READ_MESSAGES, "key_exprs": READ_SCOPE},
        {"id": "read", "permission": "allow", "flows": ["ingress"],
         "messages": READ_MESSAGES, "key_exprs": READ_SCOPE},
    ]
    subjects: list[dict[str, Any]] = [{"id": "members", "cert_common_names": names}]
    policies: list[dict[str, Any]] = [{"rules": ["receive", "read"], "subjects": ["members"]}]
    for (role, agent_id), name in zip(writers, names, strict=True):
        rules.append({"id": f"write-{name}", "permission": "allow", "flows": ["ingress"],
                      "messages": WRITE_MESSAGES, "key_exprs": write_scope(role, agent_id)})
        subjects.append({"id": name, "cert_common_names": [name]})
        policies.append({"rules": [f"write-{name}"], "subjects": [name]})
    return {"enabled": True, "default_permission": "deny", "rules": rules,
            "subjects": subjects, "policies": policies}


def count_agent_certificates(security_dir: str | Path) -> int:
    """How many agent-<i>.pem (i = 0, 1, ...) a security directory holds, without gaps."""
    n = 0
    while (Path(security_dir) / f"agent-{n}.pem").exists():
        n += 1
    return n


def secure_settings(role: str, agent_id: int | None, security_dir: str | Path, *,
                    port: int = 7447, host: str = "127.0.0.1",
                    n_agents: int | None = None) -> dict[str, Any]:
    """TLS (mutual) + ACL settings for one process; the router listens on tls/host:port."""
    name = identity(role, agent_id)
    sec = Path(security_dir).resolve()
    endpoint = f"tls/{host}:{port}"
    side = "listen" if role == "router" else "connect"
    tls = {"root_ca_certificate": str(sec / "ca.pem"), "enable_mtls": True,
           f"{side}_certificate": str(sec / f"{name}.pem"),
           f"{side}_private_key": str(sec / f"{name}.key")}
    settings = base_settings("router" if role == "router" else "client")
    settings["transport"]["link"]["tls"] = tls
    settings["transport"]["link"]["protocols"] = ["tls"]
    if role == "router":
        settings["listen"] = {"endpoints": [endpoint]}
        count = count_agent_certificates(sec) if n_agents is None else n_agents
        settings["access_control"] = access_control(count)
    else:
        settings["connect"] = {"endpoints": [endpoint], "retry": dict(CONNECT_RETRY)}
    return settings


def secure_config(role: str, agent_id: int | None, security_dir: str | Path, *,
                  port: int = 7447, host: str = "127.0.0.1",
                  n_agents: int | None = None) -> zenoh.Config:
    """The zenoh.Config of `secure_settings` (router: n_agents defaults to the cert count)."""
    return config_from_settings(secure_settings(role, agent_id, security_dir, port=port,
                                                host=host, n_agents=n_agents))

"""Deployment material: secure (TLS + ACL) Zenoh configs, test certificates, vehicle configs.

Identities are certificate common names: "router", "groundstation", "simulator" and
"agent-<id>". The router enforces who may write where (see docs/security.md):

    groundstation   formation/*/gs/**
    simulator       formation/*/sim/**
    agent-<id>      formation/*/agent/<id>/**  and  formation/*/sim/<id>/command

Every known identity may read (subscribe, query, receive) formation/**; anything else is
denied, including subscriptions wider than formation/**.
"""

from __future__ import annotations

import math
import re
import subprocess
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import zenoh

from formation.errors import ConfigError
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


# --- per-vehicle agent config -------------------------------------------------------------

CONTROLLERS = ("mpc", "rigidity")
MAX_AGENT_ID = 9999
_SWARM_NAME = re.compile(r"^[A-Za-z0-9_-]{1,32}$")
_MAVSDK_URL = re.compile(r"^(serial|udpin|udpout|tcpin|tcpout)://\S+$")


@dataclass(frozen=True)
class ControllerSettings:
    kind: str                 # "mpc" | "rigidity"
    rate_hz: float            # control loop rate
    horizon_steps: int        # NMPC prediction steps Np
    step_s: float             # NMPC prediction step
    sqp_iterations: int       # real-time iterations per control step
    rigidity_gain: float      # baseline controller gain, 1/s


@dataclass(frozen=True)
class Limits:
    max_thrust: float                   # normalised collective thrust, 0..1 (PX4 offboard)
    min_thrust: float                   # normalised, 0..max_thrust
    max_roll_pitch_rate_rad_s: float
    max_yaw_rate_rad_s: float
    max_speed_m_s: float                # rigidity baseline / fallback velocity clamp
    max_tilt_rad: float


@dataclass(frozen=True)
class AgentConfig:
    """One vehicle's `formation agent` configuration (deploy/vehicles/agent-<id>.toml)."""

    id: int
    swarm: str
    mavsdk_url: str                     # serial:///dev/ttyAMA0:921600, udpin://0.0.0.0:14540
    zenoh_config: Path | None           # JSON5, resolved against the TOML's directory
    takeoff_height_m: float
    controller: ControllerSettings
    limits: Limits
    source: Path | None = None


class _Fields:
    """Reads typed fields from one TOML table, raising ConfigError(path, dotted.field, ...)."""

    def __init__(self, path: Path, table: dict[str, Any], prefix: str = "") -> None:
        self.path, self.table, self.prefix = path, table, prefix
        self.used: set[str] = set()

    def error(self, key: str, reason: str) -> ConfigError:
        return ConfigError(self.path, self.prefix + key, reason)

    def raw(self, key: str, default: Any = ...) -> Any:
        self.used.add(key)
        if key not in self.table:
            if default is ...:
                raise self.error(key, "missing")
            return default
        return self.table[key]

    def number(self, key: str, default: Any = ..., *, low: float | None = None,
               high: float | None = None, strict_low: bool = False) -> float:
        value = self.raw(key, default)
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self.error(key, f"expected a number, got {value!r}")
        if not math.isfinite(value):
            raise self.error(key, f"must be finite, got {value}")
        if low is not None and (value <= low if strict_low else value < low):
            raise self.error(key, f"must be {'>' if strict_low else '>='} {low}, got {value}")
        if high is not None and value > high:
            raise self.error(key, f"must be <= {high}, got {value}")
        return float(value)

    def integer(self, key: str, default: Any = ..., *, low: int = 0) -> int:
        value = self.raw(key, default)
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.error(key, f"expected an integer, got {value!r}")
        if value < low:
            raise self.error(key, f"must be >= {low}, got {value}")
        return value

    def string(self, key: str, default: Any = ...) -> str:
        value = self.raw(key, default)
        if not isinstance(value, str) or not value:
            raise self.error(key, f"expected a non-empty string, got {value!r}")
        return value

    def sub(self, key: str) -> _Fields:
        value = self.raw(key, {})
        if not isinstance(value, dict):
            raise self.error(key, "expected a table")
        return _Fields(self.path, value, f"{self.prefix}{key}.")

    def no_extras(self) -> None:
        for key in self.table:
            if key not in self.used:
                raise self.error(key, "unknown field")


def load_agent_config(path: str | Path) -> AgentConfig:
    """Read and validate an agent TOML; every problem is a ConfigError naming file and field."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except OSError as exc:
        raise ConfigError(path, "<file>", f"cannot read: {exc.strerror or exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(path, "<toml>", str(exc)) from None
    top = _Fields(path, data)
    agent_id = top.integer("id")
    if agent_id > MAX_AGENT_ID:
        raise top.error("id", f"must be <= {MAX_AGENT_ID} (a key chunk), got {agent_id}")
    swarm = top.string("swarm", "default")
    if not _SWARM_NAME.match(swarm):
        raise top.error("swarm", "must match [A-Za-z0-9_-]{1,32} (a key chunk), "
                        f"got {swarm!r}")
    url = top.string("mavsdk_url")
    if not _MAVSDK_URL.match(url):
        raise top.error("mavsdk_url", "expected serial://, udpin://, udpout://, tcpin:// or "
                        f"tcpout:// followed by an address, got {url!r}")
    zenoh_path = top.raw("zenoh_config", None)
    if zenoh_path is not None:
        if not isinstance(zenoh_path, str) or not zenoh_path:
            raise top.error("zenoh_config", f"expected a path string, got {zenoh_path!r}")
        zenoh_path = (path.parent / zenoh_path) if not Path(zenoh_path).is_absolute() \
            else Path(zenoh_path)
    takeoff = top.number("takeoff_height_m", 1.0, low=0.2, high=10.0)
    controller = _controller(top.sub("controller"))
    limits = _limits(top.sub("limits"))
    top.no_extras()
    return AgentConfig(id=agent_id, swarm=swarm, mavsdk_url=url, zenoh_config=zenoh_path,
                       takeoff_height_m=takeoff, controller=controller, limits=limits,
                       source=path)


def _controller(f: _Fields) -> ControllerSettings:
    kind = f.string("kind", "mpc")
    if kind not in CONTROLLERS:
        raise f.error("kind", f"expected one of {', '.join(CONTROLLERS)}, got {kind!r}")
    settings = ControllerSettings(
        kind=kind,
        rate_hz=f.number("rate_hz", 50.0, low=1.0, high=500.0),
        horizon_steps=f.integer("horizon_steps", 15, low=1),
        step_s=f.number("step_s", 0.1, low=0.0, high=1.0, strict_low=True),
        sqp_iterations=f.integer("sqp_iterations", 1, low=1),
        rigidity_gain=f.number("rigidity_gain", 1.0, low=0.0, strict_low=True),
    )
    f.no_extras()
    return settings


def _limits(f: _Fields) -> Limits:
    max_thrust = f.number("max_thrust", 0.8, low=0.0, high=1.0, strict_low=True)
    limits = Limits(
        max_thrust=max_thrust,
        min_thrust=f.number("min_thrust", 0.05, low=0.0, high=max_thrust),
        max_roll_pitch_rate_rad_s=f.number("max_roll_pitch_rate_rad_s", 3.0, low=0.0,
                                           high=20.0, strict_low=True),
        max_yaw_rate_rad_s=f.number("max_yaw_rate_rad_s", 1.0, low=0.0, high=10.0,
                                    strict_low=True),
        max_speed_m_s=f.number("max_speed_m_s", 1.5, low=0.0, high=20.0, strict_low=True),
        max_tilt_rad=math.radians(f.number("max_tilt_deg", 30.0, low=0.0, high=80.0,
                                           strict_low=True)),
    )
    f.no_extras()
    return limits

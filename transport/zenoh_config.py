"""Zenoh configurations for the runtime, and the `formation router` process.

Every session the runtime opens is built here: peers, clients and the Python-process router
share one base (no multicast scouting, explicit endpoints, a 2 s transport lease so a hung
process is dropped quickly, and a fast connect back-off so clients resume within ~0.3 s of a
router restart). Deployment files under deploy/zenoh/ load through `load_zenoh_config`.
"""

from __future__ import annotations

import json
import re
import signal
import threading
from collections.abc import Sequence
from pathlib import Path
from typing import Annotated, Any

import typer
import zenoh

from formation.errors import ConfigError

DEFAULT_ROUTER_LISTEN = "tcp/0.0.0.0:7447"
LEASE_MS = 2000
"""Transport lease announced to every neighbour: a silent (hung) process is dropped after it."""
KEEP_ALIVE_PER_LEASE = 4
CONNECT_RETRY: dict[str, float] = {
    "period_init_ms": 100,
    "period_max_ms": 300,
    "period_increase_factor": 1.5,
}
"""Back-off for (re)connecting to configured endpoints: resumes ~0.2 s after a router restart."""
SECURITY_DIR_PLACEHOLDER = "/etc/formation/security"
"""Prefix of certificate paths in the shipped *-secure.json5 files; see `load_zenoh_config`."""


def base_settings(mode: str) -> dict[str, Any]:
    """The settings every runtime session shares, as a plain dict (JSON5-compatible)."""
    return {
        "mode": mode,
        "scouting": {"multicast": {"enabled": False}, "gossip": {"enabled": False}},
        "transport": {"link": {"tx": {"lease": LEASE_MS, "keep_alive": KEEP_ALIVE_PER_LEASE}}},
    }


def config_from_settings(settings: dict[str, Any]) -> zenoh.Config:
    """A zenoh.Config from a settings dict; ConfigError (naming the field) when zenoh rejects it."""
    try:
        return zenoh.Config.from_json5(json.dumps(settings))
    except zenoh.ZError as exc:
        field, reason = _describe_zenoh_error(str(exc))
        raise ConfigError(None, field, reason) from None


def peer_settings(listen: Sequence[str], connect: Sequence[str]) -> dict[str, Any]:
    settings = base_settings("peer")
    settings["listen"] = {"endpoints": list(listen)}
    settings["connect"] = {"endpoints": list(connect), "retry": dict(CONNECT_RETRY)}
    return settings


def client_settings(connect: Sequence[str]) -> dict[str, Any]:
    if not connect:
        raise ConfigError(None, "connect.endpoints", "a client needs at least one endpoint")
    settings = base_settings("client")
    settings["connect"] = {"endpoints": list(connect), "retry": dict(CONNECT_RETRY)}
    return settings


def router_settings(listen: Sequence[str]) -> dict[str, Any]:
    """A router with gossip scouting on: peers that dial it find each other and mesh (with
    gossip off, peer sessions behind a router never see each other's data)."""
    if not listen:
        raise ConfigError(None, "listen.endpoints", "a router needs at least one endpoint")
    settings = base_settings("router")
    settings["listen"] = {"endpoints": list(listen)}
    settings["scouting"]["gossip"] = {"enabled": True}
    return settings


def peer_config(listen: list[str], connect: list[str]) -> zenoh.Config:
    """Peer mode: listens on `listen`, dials `connect` (retrying), no multicast scouting."""
    return config_from_settings(peer_settings(listen, connect))


def client_config(connect: list[str]) -> zenoh.Config:
    """Client mode: all traffic goes through the router(s) at `connect`; survives restarts."""
    return config_from_settings(client_settings(connect))


def router_config(listen: list[str]) -> zenoh.Config:
    """Router mode, listening on `listen` (e.g. ["tcp/0.0.0.0:7447"])."""
    return config_from_settings(router_settings(listen))


def load_zenoh_config(path: str | Path, security_dir: str | Path | None = None) -> zenoh.Config:
    """Load a JSON5 Zenoh config; ConfigError naming the file (and field or line) when bad.

    With `security_dir`, certificate paths starting with /etc/formation/security are moved
    under that directory (so the shipped *-secure.json5 files work with test certificates).
    """
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ConfigError(path, "<file>", f"cannot read: {exc.strerror or exc}") from None
    if security_dir is not None:
        text = text.replace(SECURITY_DIR_PLACEHOLDER, str(Path(security_dir).resolve()))
    try:
        return zenoh.Config.from_json5(text)
    except zenoh.ZError as exc:
        message = str(exc)
    try:  # from_file reports the line and column that from_json5 leaves out
        zenoh.Config.from_file(str(path))
    except zenoh.ZError as exc:
        message = str(exc)
    field, reason = _describe_zenoh_error(message)
    raise ConfigError(path, field, reason)


_UNKNOWN = re.compile(r"unknown (?:field|variant) `([^`]+)`")
_LOCATION = re.compile(r"line: (\d+), column: (\d+)")
_PEST_LOCATION = re.compile(r"-->\s*(\d+):(\d+)")
_MSG = re.compile(r'msg: "((?:[^"\\]|\\.)*)"')
_ZENOH_SOURCE = re.compile(r"\s+at /\S+\.rs:\d+\.?$")


def _describe_zenoh_error(message: str) -> tuple[str, str]:
    """(field, reason) from a zenoh config error message (serde or JSON5 syntax)."""
    message = _ZENOH_SOURCE.sub("", message).strip()
    location = _LOCATION.search(message) or _PEST_LOCATION.search(message)
    where = f" (line {location.group(1)}, column {location.group(2)})" if location else ""
    msg = _MSG.search(message)
    reason = msg.group(1).replace('\\"', '"') if msg else message.splitlines()[-1].lstrip("= ")
    unknown = _UNKNOWN.search(reason)
    if unknown and reason.startswith("unknown field"):
        return unknown.group(1), reason + where
    if _PEST_LOCATION.search(message):
        return "<json5 syntax>", f"{reason}{where}"
    return "<value>", reason + where


def open_session(config: zenoh.Config) -> zenoh.Session:
    """Open a session; a ZError becomes a RuntimeError that says what failed. Zenoh's own log
    goes to stderr at the level RUST_LOG gives (e.g. RUST_LOG=zenoh_transport=debug), else
    errors only."""
    zenoh.init_log_from_env_or("error")
    try:
        return zenoh.open(config)
    except zenoh.ZError as exc:
        reason = _ZENOH_SOURCE.sub("", str(exc))
        raise RuntimeError(f"cannot open zenoh session: {reason}") from None


def run_router(
    listen: Sequence[str] | None = None,
    config_file: str | Path | None = None,
    *,
    stop: threading.Event | None = None,
    security_dir: str | Path | None = None,
) -> None:
    """Run a Zenoh router in this process until SIGTERM/SIGINT (or `stop` is set).

    Endpoints: `listen` if given, else the config file's, else tcp/0.0.0.0:7447. The mode is
    always "router". Prints one "router listening on ..." line once the session is open. The
    session is closed on every exit path.
    """
    if config_file is not None:
        config = load_zenoh_config(config_file, security_dir)
        if listen or not _listen_endpoints(config):
            endpoints = list(listen or [DEFAULT_ROUTER_LISTEN])
            config.insert_json5("listen/endpoints", json.dumps(endpoints))
    else:
        config = router_config(list(listen or [DEFAULT_ROUTER_LISTEN]))
    serve_router(config, stop=stop)


def serve_router(config: zenoh.Config, *, stop: threading.Event | None = None) -> None:
    """Hold a router session open on `config` until SIGTERM/SIGINT or `stop`; always close it."""
    config.insert_json5("mode", json.dumps("router"))
    stop = stop or threading.Event()
    previous = _install_stop_handlers(stop)
    try:
        session = open_session(config)
        try:
            endpoints = ", ".join(_listen_endpoints(config))
            print(f"router listening on {endpoints} (zid {session.zid()})", flush=True)
            while not stop.wait(0.2):
                pass
        finally:
            session.close()
    finally:
        _restore_handlers(previous)


def _listen_endpoints(config: zenoh.Config) -> list[str]:
    """The router's listen endpoints (a file may give a per-mode dict, or nothing)."""
    endpoints = json.loads(config.get_json("listen/endpoints") or "[]")
    if isinstance(endpoints, dict):
        endpoints = endpoints.get("router") or []
    return list(endpoints)


def _install_stop_handlers(stop: threading.Event) -> dict[int, Any]:
    if threading.current_thread() is not threading.main_thread():
        return {}
    previous: dict[int, Any] = {}
    for signum in (signal.SIGTERM, signal.SIGINT):
        previous[signum] = signal.signal(signum, lambda *_: stop.set())
    return previous


def _restore_handlers(previous: dict[int, Any]) -> None:
    for signum, handler in previous.items():
        signal.signal(signum, handler)


def router(
    listen: Annotated[
        str | None,
        typer.Option(help="Comma-separated endpoints to listen on "
                     f"(default: the config file's, else {DEFAULT_ROUTER_LISTEN})."),
    ] = None,
    zenoh_config: Annotated[
        Path | None, typer.Option(help="JSON5 Zenoh config (e.g. deploy/zenoh/router.json5).")
    ] = None,
    security_dir: Annotated[
        Path | None,
        typer.Option(help="Directory replacing /etc/formation/security in the config's paths."),
    ] = None,
) -> None:
    """Run the Zenoh router (on the ground-station computer) until SIGTERM or Ctrl-C."""
    endpoints = [e.strip() for e in listen.split(",") if e.strip()] if listen else None
    try:
        run_router(endpoints, zenoh_config, security_dir=security_dir)
    except (ConfigError, RuntimeError) as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None

"""Opening a process's Zenoh session from the common command-line options.

Default (no --zenoh-config): peer mode on loopback, listening on an ephemeral port, dialling
the swarm's endpoint(s) with gossip scouting on, so peers find each other through the first
contact and mesh directly. No multicast scouting (slow or blocked on many networks).
`--zenoh-config FILE` takes a real deployment (client mode, a router, other hosts).
"""

from __future__ import annotations

from pathlib import Path

import zenoh

from transport.bus import Bus
from transport.zenoh_config import (
    config_from_settings,
    load_zenoh_config,
    open_session,
    peer_settings,
    router_settings,
)

DEFAULT_SWARM = "default"
DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"


def runtime_config(zenoh_config: Path | None, connect: list[str] | None,
                   listen: list[str] | None = None, security_dir: Path | None = None
                   ) -> zenoh.Config:
    if zenoh_config is not None:
        return load_zenoh_config(zenoh_config, security_dir)
    settings = peer_settings(listen or ["tcp/127.0.0.1:0"], connect or [DEFAULT_ENDPOINT])
    settings["scouting"]["gossip"] = {"enabled": True}
    return config_from_settings(settings)


def swarm_router_config(listen: list[str]) -> zenoh.Config:
    """The swarm launcher's rendezvous: a router on loopback that peers gossip through."""
    return config_from_settings(router_settings(listen))


def open_bus(swarm: str, sender: str, zenoh_config: Path | None = None,
             connect: list[str] | None = None, listen: list[str] | None = None,
             security_dir: Path | None = None) -> Bus:
    session = open_session(runtime_config(zenoh_config, connect, listen, security_dir))
    return Bus(session, swarm, sender)

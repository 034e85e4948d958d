"""The swarm report's gs_commands: the observer (launcher.report.SwarmObserver) records what
the ground station commands over a real Zenoh session, and the report keeps the in-flight
ones with their time since the start, the start itself and repeats left out."""

from __future__ import annotations

import time
import uuid

import pytest

from formation.spec import load_formation, resolve_formation
from launcher.report import SwarmObserver
from protocol import keys
from protocol import messages as m
from tests.conftest import free_port
from transport.bus import Bus
from transport.zenoh_config import config_from_settings, open_session, peer_settings

pytestmark = pytest.mark.serial


def test_the_observer_keeps_the_ground_stations_commands_in_flight() -> None:
    swarm, endpoint = f"r-{uuid.uuid4().hex[:8]}", f"tcp/127.0.0.1:{free_port()}"
    observer_bus = Bus(open_session(config_from_settings(peer_settings([endpoint], []))),
                       swarm, "report")
    gs_bus = Bus(open_session(config_from_settings(peer_settings(["tcp/127.0.0.1:0"],
                                                                 [endpoint]))), swarm, "gs")
    try:
        observer = SwarmObserver(observer_bus, load_formation(resolve_formation("fig4-3")))
        command = gs_bus.publisher(keys.gs_command(swarm), m.Command)
        deadline = time.monotonic() + 10.0
        while not observer.gs_commands and time.monotonic() < deadline:  # until routed
            command.put(command="start", target="all")
            time.sleep(0.05)
        assert observer.gs_commands, "no command reached the observer"
        assert observer.flight_commands() == []  # before the flight: nothing
        observer.start_s = time.time()
        command.put(command="start", target="all")  # the ground station's own start
        command.put(command="hold", target="all")
        command.put(command="hold", target="all")  # its 1 Hz repeat: not a new command
        command.put(command="land", target=2)
        deadline = time.monotonic() + 5.0
        while len(observer.flight_commands()) < 2 and time.monotonic() < deadline:
            time.sleep(0.02)
        kept = observer.flight_commands()
        assert [(c, target) for _, c, target in kept] == [("hold", "all"), ("land", "2")]
        assert all(0.0 <= t < 5.0 for t, _, _ in kept)
        observer.end_s = time.time()
        command.put(command="hold", target="all")  # after the flight ended
        time.sleep(0.3)
        assert len(observer.flight_commands()) == 2
    finally:
        gs_bus.close()
        observer_bus.close()

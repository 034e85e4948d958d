"""The ground station's motion reference (groundstation/process.py): sent when the motion
or the measured scale changes, else at GsOptions.motion_keepalive_hz, over a real Zenoh
session to a subscriber of its own."""

from __future__ import annotations

import threading
import time

import pytest

from formation.spec import load_formation, resolve_formation
from formation.trivial import TrivialMotion
from groundstation.process import GroundStation, GsOptions
from protocol import keys
from protocol import messages as m
from tests.conftest import free_port
from transport.session import open_bus, swarm_router_config
from transport.zenoh_config import open_session

pytestmark = pytest.mark.serial


def _received_per_s(moving: bool, seconds: float = 2.0) -> float:
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    swarm = "motionrate"
    router = open_session(swarm_router_config([endpoint]))
    gs_bus = open_bus(swarm, "gs", connect=[endpoint])
    probe = open_bus(swarm, "probe", connect=[endpoint])
    got: list[m.MotionRef] = []
    try:
        probe.subscribe(keys.gs_motion(swarm), m.MotionRef, lambda msg, _k: got.append(msg))
        station = GroundStation(gs_bus, load_formation(resolve_formation("fig4-3")),
                                GsOptions(motion_hz=50.0, motion_keepalive_hz=10.0))
        if moving:  # a stick moved every tick
            station.motion_source = lambda now: TrivialMotion(velocity_world=(now % 1.0, 0, 0))
        stop = threading.Event()
        worker = threading.Thread(target=station.run, args=(stop,))
        time.sleep(0.5)  # the subscriber's declaration reaches the router
        worker.start()
        time.sleep(0.5)
        start = len(got)
        time.sleep(seconds)
        rate = (len(got) - start) / seconds
        stop.set()
        worker.join(5.0)
        return rate
    finally:
        probe.close()
        gs_bus.close()
        router.close()


def test_an_unchanged_motion_goes_at_the_keepalive_rate_a_changing_one_every_tick() -> None:
    still = _received_per_s(moving=False)
    moving = _received_per_s(moving=True)
    assert 7.0 <= still <= 12.0, still  # 10 Hz keep-alive, not 50
    assert moving >= 40.0, moving  # every 50 Hz tick

"""On the direct `zenoh` path too, a crashed vehicle is reported 'landed', never 'flying'.

The real simulator (SimProcess, its real-time loop) publishes each vehicle's sensed state on a
real Zenoh session; an AgentProcess on a second session flies vehicle 0 through the `zenoh`
backend. Commanding zero thrust drops the vehicle from 2 m: the simulator marks it crashed,
its state says disarmed, and the agent's status says 'landed' from then on.
"""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from agent.core import AgentCore, AgentCoreConfig
from agent.process import AgentLoopConfig, AgentProcess
from agent.vehicle_zenoh import ZenohVehicle
from formation.spec import load_formation, resolve_formation
from formation.types import ThrustRates
from formation.vehicle import VehicleParams
from simulator.process import SimOptions, SimProcess
from tests.conftest import free_port
from tests.test_mavlink import wait_for
from transport.session import open_bus

pytestmark = pytest.mark.serial


def test_a_crashed_vehicle_on_the_zenoh_path_is_reported_landed() -> None:
    spec = load_formation(resolve_formation("fig4-3"))
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    swarm = f"crash{free_port()}"
    sim_bus = open_bus(swarm, "sim", listen=[endpoint])
    agent_bus = open_bus(swarm, f"agent/{spec.ids[0]}", connect=[endpoint])
    stop = threading.Event()
    try:
        sim = SimProcess(spec, spec.positions + [0.0, 0.0, 2.0], spec.yaws_rad, sim_bus,
                         VehicleParams(), SimOptions(noise=False))
        runner = threading.Thread(target=sim.run, args=(stop,), daemon=True)
        runner.start()
        vehicle = ZenohVehicle(agent_bus, spec.ids[0])
        vehicle.start(timeout_s=10.0)
        core = AgentCore(spec.ids[0], VehicleParams(), AgentCoreConfig(controller="rigidity"))
        process = AgentProcess(core, agent_bus, vehicle, AgentLoopConfig(autostart=True))
        step = process.tick(time.time())
        assert vehicle.status().armed and process.status_mode(time.time(), step) != "landed"
        deadline = time.monotonic() + 5.0
        while not sim.swarm.crashed()[0]:
            assert time.monotonic() < deadline, "the vehicle did not crash"
            process._send(ThrustRates(0.0, np.zeros(3)), time.time(), 0.0)
            time.sleep(0.02)
        wait_for(lambda: not vehicle.status().armed, 3.0)
        for _ in range(5):  # the agent keeps ticking: it stays 'landed'
            step = process.tick(time.time())
            assert process.status_mode(time.time(), step) == "landed"
            time.sleep(0.05)
    finally:
        stop.set()
        agent_bus.close()
        sim_bus.close()

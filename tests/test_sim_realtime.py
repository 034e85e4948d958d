"""`formation sim`'s real-time loop: a simulator slower than real time drops its lag (counted
in slipped_s) instead of catching it up in ever longer bursts, so it keeps publishing; a
vehicle-vehicle contact is reported in its stats and log."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from formation.spec import FormationSpec, load_formation, resolve_formation
from formation.vehicle import VehicleParams
from protocol import keys
from protocol import messages as m
from simulator.process import SimOptions, SimProcess
from simulator.stats import SimStats
from tests.conftest import free_port
from transport.session import open_bus

pytestmark = pytest.mark.serial


def test_a_simulator_behind_the_wall_clock_drops_the_lag_and_reports_it(tmp_path):
    spec = load_formation(resolve_formation("fig4-3"))
    bus = open_bus(f"rt{free_port()}", "sim", listen=[f"tcp/127.0.0.1:{free_port()}"])
    # a 10 us physics step: several times slower than real time for three vehicles
    options = SimOptions(physics_dt_s=1e-5, noise=False, max_catch_up_s=0.01)
    arrivals: list[float] = []  # the simulated time at each of vehicle 0's sensor frames
    bus.subscribe(keys.sim_bearings(bus.swarm, spec.ids[0]), m.SimBearings,
                  lambda _msg, _key: arrivals.append(sim.swarm.time_s))
    try:
        sim = SimProcess(spec, spec.positions + [0.0, 0.0, 2.0], spec.yaws_rad, bus,
                         VehicleParams(), options)
        stop = threading.Event()
        runner = threading.Thread(target=sim.run, args=(stop,))
        started = time.monotonic()
        runner.start()
        time.sleep(1.5)  # at least 1.5 s behind, and 3 states however slow the machine
        deadline = time.monotonic() + 10.0
        while len(arrivals) < 3 and time.monotonic() < deadline:
            time.sleep(0.05)
        stop.set()
        runner.join(10.0)
        wall_s = time.monotonic() - started
        stats = sim.stats_summary()
        sim.write_stats(tmp_path / "stats.json")
    finally:
        bus.close()
    assert stats.slipped_s > 0.5 and stats.overruns > 0
    # what was simulated plus what slipped is the wall time, up to the last tick and one
    # catch-up (bounded: options.max_catch_up_s); the lag was never flown in a burst
    assert abs(wall_s - (sim.swarm.time_s + stats.slipped_s)) < 0.5
    # every tick advances at most period + max_catch_up_s of simulated time, so the states
    # keep coming however slow the machine (the unbounded catch-up flew the whole lag in one
    # ever longer burst per tick: seconds of simulated time between two frames here)
    assert len(arrivals) >= 3 and max(np.diff(arrivals)) < 0.25, np.diff(arrivals)
    assert SimStats.from_json((tmp_path / "stats.json").read_text()) == stats


def test_realtime_simulator_reports_a_contact_in_its_stats_and_log(tmp_path, caplog) -> None:
    """`formation sim`: two vehicles started 0.2 m apart touch at once; the stats file and
    the log say when and which."""
    spec = FormationSpec((4, 7), np.array([[0.0, 0.0, 2.0], [0.2, 0.0, 2.0]]), np.zeros(2),
                         np.array([[0, 1], [1, 0]]), "touching")
    bus = open_bus(f"ct{free_port()}", "sim", listen=[f"tcp/127.0.0.1:{free_port()}"])
    try:
        sim = SimProcess(spec, spec.positions, spec.yaws_rad, bus, VehicleParams(),
                         SimOptions(noise=False))
        stop = threading.Event()
        runner = threading.Thread(target=sim.run, args=(stop,))
        with caplog.at_level("WARNING"):
            runner.start()
            time.sleep(0.5)
            stop.set()
            runner.join(10.0)
        sim.write_stats(tmp_path / "stats.json")
    finally:
        bus.close()
    stats = SimStats.from_json((tmp_path / "stats.json").read_text())
    assert len(stats.collisions) == 1
    t, a, b = stats.collisions[0]
    assert (a, b) == (4, 7) and 0.0 <= t < 0.1
    assert "vehicles 4 and 7 collided" in caplog.text

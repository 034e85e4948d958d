"""Process faults, each with its expected outcome: agent, ground station, simulator and router
killed and restarted; the solver failing or overrunning. Numbers: docs/reliability.md."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from agent.nmpc import NmpcInputs, NmpcResult
from agent.process import AgentProcess
from agent.vehicle import CommandStamp, VehicleStatus
from formation.metrics import THRESHOLD_DEG
from formation.types import ThrustRates, VehicleState
from groundstation.process import GsOptions
from tests.conftest import free_port
from tests.swarm_harness import Observer, TestSwarm, wait_for
from tests.test_reliability_input import (
    IN_OFFBOARD,
    SPEC,
    make_process,
    sent_statuses,
    within_bounds,
)
from transport.zenoh_config import client_settings

pytestmark = pytest.mark.serial

IDS = list(SPEC.ids)
OFFBOARD_TIMEOUT_S = 0.3  # the mavsdk backend's watchdog; sim: 0.5 s; COM_OF_LOSS_T 0.3 s


# --- solver failures and overruns (in-process, real NMPC) ----------------------------------------

def level_state() -> VehicleState:
    return VehicleState(stamp_s=time.time(), quaternion=np.array([1.0, 0, 0, 0]),
                        rates_body_rad_s=np.zeros(3), velocity_world_m_s=np.zeros(3),
                        accel_body_m_s2=np.array([0, 0, 9.81]))


class LiveVehicle:
    """Fresh level state on every read; records when each command arrived."""

    commands_on_bus = True
    link_ok = True
    mode = "offboard"

    def __init__(self) -> None:
        self.sent: list[tuple[float, ThrustRates]] = []

    def state(self) -> VehicleState:
        return level_state()

    def send(self, command: ThrustRates, stamp: CommandStamp) -> int:
        self.sent.append((time.monotonic(), command))
        return 0

    def autopilot_hold(self) -> None: ...

    def land(self) -> None: ...

    def start(self, timeout_s: float, cancel: threading.Event | None = None) -> None: ...

    def resume_offboard(self, timeout_s: float) -> None: ...

    def status(self) -> VehicleStatus:
        return IN_OFFBOARD

    def shutdown(self) -> None: ...


def fly(process: AgentProcess, seconds: float, bearings: Callable[[int], np.ndarray]
        ) -> list[tuple[float, ThrustRates]]:
    """Run the real 50 Hz loop for `seconds`, feeding bearings(now) at 30 Hz."""
    vehicle = LiveVehicle()
    process.vehicle = vehicle
    stop = threading.Event()
    loop = threading.Thread(target=process.run, args=(stop,), daemon=True)
    loop.start()
    end = time.monotonic() + seconds
    assert process.core.reference is not None
    targets = process.core.reference.out_neighbours(IDS[0])
    while time.monotonic() < end:
        process.core.on_own_bearings(targets, bearings(len(targets)), time.time())
        time.sleep(1 / 30)
    stop.set()
    loop.join(5.0)
    return vehicle.sent


def max_gap(sent: list[tuple[float, ThrustRates]]) -> float:
    return float(np.max(np.diff([t for t, _ in sent])))


def desired(n: int) -> np.ndarray:
    return np.array([[1.0, 0.0, 0.0]] * n)


@pytest.mark.parametrize("fault", ["tiny_budget", "nan_bearings", "slow_solver"])
def test_solver_fault_uses_fallback_counts_it_and_never_leaves_a_command_gap(
        fault: str, monkeypatch: pytest.MonkeyPatch) -> None:
    """Injected: a 1 us time budget, NaN bearings, or a solver that takes 80 ms (4 periods).
    The command comes from a fallback (counted), stays bounded, and never stops."""
    if fault == "tiny_budget":
        process, _ = make_process("mpc", time_budget_ms=1e-3)
    else:
        process, _ = make_process("mpc")
    bearings = desired
    if fault == "nan_bearings":
        bearings = lambda n: np.full((n, 3), np.nan)  # noqa: E731
    nmpc = process.core.nmpc
    assert nmpc is not None
    if fault == "slow_solver":
        solve = nmpc.solve

        def slow(inputs: NmpcInputs) -> NmpcResult:
            time.sleep(0.08)
            return solve(inputs)

        monkeypatch.setattr(nmpc, "solve", slow)  # not left on the shared, cached NMPC
    sent = fly(process, 2.0, bearings)
    statuses = sent_statuses(process)
    gap = max_gap(sent)
    print(f"{fault}: {len(sent)} commands, fallbacks {process.fallbacks}, deadline misses "
          f"{process.deadline_misses}, max gap {gap * 1e3:.0f} ms, solver status "
          f"{sorted({s.solver_status for s in statuses})}")
    assert all(within_bounds(c) for _, c in sent)
    assert gap < OFFBOARD_TIMEOUT_S
    if fault == "slow_solver":
        assert process.deadline_misses >= len(sent) // 2
        assert len(sent) >= 15
    else:
        assert len(sent) >= 80 and process.fallbacks >= len(sent) - 5
        wanted = "no_data" if fault == "nan_bearings" else "fallback"
        assert any(s.solver_status.startswith(wanted) for s in statuses)


def test_nmpc_invalid_input_gives_its_hover_fallback() -> None:
    process, _ = make_process("mpc")
    nan3 = np.full((4, 3), np.nan)
    assert process.core.nmpc is not None
    result = process.core.nmpc.solve(NmpcInputs(
        quaternion_world=np.array([1.0, 0, 0, 0]), velocity_world=np.zeros(3),
        bearings_yaw=nan3, desired_bearings_yaw=nan3, slot_weights=np.ones(4),
        d_hat_m=np.full(4, 2.0), velocity_desired_yaw=np.zeros(3), yaw_rate_desired_rad_s=0.0,
        formation_velocity_yaw=np.zeros(3)))
    assert result.status == "invalid_input" and within_bounds(result.command)


# --- process faults in a flying swarm ------------------------------------------------------------

def started(tmp: Path, **options: Any) -> tuple[TestSwarm, Observer]:
    swarm = TestSwarm(tmp, 3, router_port=free_port(), swarm=f"f{free_port()}", **options)
    swarm.start()
    obs = swarm.observer()
    assert obs.wait_flying(3, 120.0), swarm.procs.log("agent-0")[-3000:]
    return swarm, obs


def test_killed_agent_is_dropped_by_the_others_and_rejoins(tmp_path: Path) -> None:
    """SIGKILL agent 2 (zenoh backend): its vehicle fails safe (sim command timeout), the
    others stay flying on the remaining edge; restarted, it rejoins and flies again."""
    swarm, obs = started(tmp_path)
    with swarm:
        time.sleep(2.0)
        t_kill = time.time()
        swarm.kill("agent-2")
        assert wait_for(lambda: 2 not in obs.alive, 3.0)
        left_s = obs.leaves[2] - t_kill
        time.sleep(2.0)
        others = [obs.last_status(i).mode for i in IDS[:2]]
        swarm.restart("agent-2")
        t_restart = time.time()
        assert wait_for(lambda: obs.modes.get(2) == "flying" and 2 in obs.alive
                        and obs.history[2][-1][0] > t_restart, 60.0)
        rejoin_s = time.time() - t_restart
        swarm.stop()
        stats, sim_log = swarm.sim_stats(), swarm.procs.log("sim")
    print(f"agent kill: token gone after {left_s * 1e3:.0f} ms, others {others}, "
          f"failsafes {stats.get('failsafes')}, flying again {rejoin_s:.1f} s after restart")
    assert others == ["flying", "flying"]
    assert "vehicle 2: no command" in sim_log and stats["failsafes"] >= 1


@pytest.mark.slow
def test_killed_mavsdk_agent_vehicle_fails_safe_and_agent_rejoins(tmp_path: Path) -> None:
    """--vehicle mavsdk: the PX4-like endpoint flies the last rate setpoint for COM_OF_LOSS_T
    (0.3 s, set by the agent; PX4's default 1 s dropped the vehicle in some runs), then enters
    its failsafe; the restarted agent takes the vehicle over (or re-arms it) and flies again."""
    swarm, obs = started(tmp_path, vehicle="mavsdk", mavlink_base_port=free_port() // 2 + 20000)
    with swarm:
        time.sleep(2.0)
        swarm.kill("agent-1")
        time.sleep(2.5)
        others = [obs.last_status(i).mode for i in (0, 2)]
        swarm.restart("agent-1")
        t_restart = time.time()
        ok = wait_for(lambda: obs.modes.get(1) == "flying"
                      and obs.history[1][-1][0] > t_restart, 90.0)
        rejoin_s = time.time() - t_restart
        swarm.stop()
        sim_log = swarm.procs.log("sim")
        crashed = swarm.sim_stats().get("crashed", [])
    print(f"mavsdk agent kill: others {others}, flying again {rejoin_s:.1f} s after restart, "
          f"crashed {crashed}")
    assert others == ["flying", "flying"] and ok
    assert "failsafe" in sim_log.lower()
    assert 1 not in crashed  # the stale rate setpoint must not drop it


def test_groundstation_killed_agents_keep_formation_then_hold(tmp_path: Path) -> None:
    """SIGKILL the gs: agents keep flying the last formation with zero trivial motion, and
    hold after --gs-timeout (3 s here) without its heartbeat."""
    swarm, obs = started(tmp_path, extra={"agent": ["--gs-timeout", "3"]})
    with swarm:
        time.sleep(2.0)
        t_kill = time.time()
        swarm.kill("gs")
        time.sleep(2.0)
        flying = [obs.last_status(i).mode for i in IDS]
        error_flying = obs.error_deg(1.0)
        held = wait_for(lambda: all(obs.modes.get(i) == "hold" for i in IDS), 4.0)
        hold_s = time.time() - t_kill
        moved = obs.positions_between(t_kill + 0.5, time.time())
        drift = float(np.max(np.linalg.norm(moved[-1] - moved[0], axis=1)))
        swarm.stop()
    print(f"gs kill: modes at 2 s {flying}, error {error_flying:.2f} deg, hold after "
          f"{hold_s:.1f} s, max drift {drift:.2f} m")
    # the 3 s count from the last heartbeat, which left up to one heartbeat period before
    # the kill
    earliest = 3.0 - 1.0 / GsOptions().heartbeat_hz
    assert flying == ["flying"] * 3 and held and earliest <= hold_s <= 6.5
    assert drift < 0.5


def test_simulator_restart_agents_hold_then_resume(tmp_path: Path) -> None:
    swarm, obs = started(tmp_path)
    with swarm:
        time.sleep(1.0)
        swarm.kill("sim")
        t_kill = time.time()
        held = wait_for(lambda: all(obs.last_status(i).solver_status == "no_state"
                                    for i in IDS), 3.0)
        hold_s = time.time() - t_kill
        swarm.restart("sim")
        t_restart = time.time()
        resumed = wait_for(lambda: all(obs.history[i][-1][1].solver_status == "ok"
                                       and obs.history[i][-1][0] > t_restart + 0.5
                                       for i in IDS), 60.0)
        resume_s = time.time() - t_restart
        converged = wait_for(lambda: obs.error_deg(1.0) <= THRESHOLD_DEG, 20.0, 0.2)
        error = obs.error_deg(1.0)
        swarm.stop()
    print(f"sim restart: agents hold {hold_s:.2f} s after the kill, resume {resume_s:.1f} s "
          f"after the restart, error {error:.2f} deg")
    assert held and resumed and converged


def test_router_restart_in_client_mode_sessions_resume(tmp_path: Path) -> None:
    """Client-mode deployment (every process a client of one router): SIGKILL the router,
    start it again; every session resumes without a process restart. Time measured."""
    port = free_port()
    config = tmp_path / "client.json5"
    import json

    config.write_text(json.dumps(client_settings([f"tcp/127.0.0.1:{port}"])))
    names = ["sim", "gs", *[f"agent-{i}" for i in IDS]]
    swarm = TestSwarm(tmp_path, 3, router_port=port, mode="client", swarm="rr",
                      configs=dict.fromkeys(names, config))
    with swarm:
        swarm.start()
        obs = swarm.observer()
        assert obs.wait_flying(3, 120.0)
        pids = {n: swarm.procs.children[n].pid for n in names}
        time.sleep(1.0)
        swarm.kill("router")
        time.sleep(1.0)
        t_up = time.time()
        swarm.restart("router")
        router_s = time.time() - t_up
        back = {}

        def resumed() -> bool:
            for i in IDS:
                if i not in back and obs.history[i] and obs.history[i][-1][0] > t_up:
                    back[i] = obs.history[i][-1][0] - t_up
            return len(back) == len(IDS)

        ok = wait_for(resumed, 30.0, 0.01)
        flying = wait_for(lambda: all(obs.history[i][-1][0] > t_up and obs.history[i][-1][1]
                                      .mode == "flying" for i in IDS), 20.0)
        same = all(swarm.procs.children[n].pid == pids[n] and swarm.procs.alive(n)
                   for n in names)
        swarm.stop()
    print(f"router restart: router up in {router_s:.2f} s, statuses back after "
          f"{ {i: round(v, 2) for i, v in back.items()} } s")
    assert ok and flying and same
    assert max(back.values()) < 5.0  # seconds (not the 5 deg threshold)

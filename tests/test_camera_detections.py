"""Camera detections (docs/math.md item 21): each camera reports every vehicle in its cone,
not only its out-neighbours, with a range from its apparent size; the agent uses a fresh
range as d_hat (its own, or the one its neighbour's camera measured of it) and keeps a
detected vehicle in no slot at d_min."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from agent.core import AgentCore, AgentCoreConfig
from agent.fallback import CLEARANCE_GAIN_1_S, CLEARANCE_SPEED_M_S, clearance_velocity
from agent.modes import DHatMode, StepMode
from agent.nmpc import BearingNmpc, NmpcConfig
from agent.reference import reference_from_spec
from campaign.montecarlo import CampaignConfig
from formation.spec import FormationSpec
from formation.types import VehicleState
from formation.vehicle import VehicleParams
from simulator.sensors import DETECTION_RANGE_M, emulate_detections
from simulator.world import SimulatedSwarm

NOW_S = 10.0
LEVEL = np.array([1.0, 0.0, 0.0, 0.0])


def _angles_off_x_deg(vectors: np.ndarray) -> np.ndarray:
    return np.degrees(np.arccos(vectors[:, 0] / np.linalg.norm(vectors, axis=1)))


def test_detections_are_every_vehicle_in_the_cone_and_in_range() -> None:
    """Observer 0 level, facing +x, 120 deg camera: ahead (2 m), 45 deg left (1.4 m), 90 deg
    left, behind, and ahead beyond DETECTION_RANGE_M; only the first two are detected, with
    their body-frame bearings and true ranges (no noise)."""
    others = np.array([[2.0, 0.0, 0.0], [1.0, 1.0, 0.0], [0.0, 2.0, 0.0], [-1.0, 0.0, 0.0],
                       [DETECTION_RANGE_M + 1.0, 0.0, 0.0]])
    positions = np.vstack([np.zeros(3), others]) + [0.0, 0.0, 3.0]
    yaws = np.radians([0.0, 180.0, 90.0, -30.0, 0.0, 45.0])
    quaternions = np.array([[math.cos(y / 2), 0.0, 0.0, math.sin(y / 2)] for y in yaws])
    seen = emulate_detections(positions, quaternions, 120.0, range_noise=0.0)
    mine = {d.target: d for d in seen if d.observer == 0}
    inside = (_angles_off_x_deg(others) <= 60.0) & (np.linalg.norm(others, axis=1)
                                                    <= DETECTION_RANGE_M)
    assert set(mine) == {k + 1 for k in np.flatnonzero(inside)} == {1, 2}
    for target, d in mine.items():
        delta = others[target - 1]
        assert d.distance_m == pytest.approx(float(np.linalg.norm(delta)))
        assert np.allclose(d.bearing_body, delta / np.linalg.norm(delta))
    for observer, yaw in enumerate(yaws):  # every camera, against the angle computed here
        axis = np.array([math.cos(yaw), math.sin(yaw), 0.0])
        expected = set()
        for target in range(len(positions)):
            delta = positions[target] - positions[observer]
            distance = float(np.linalg.norm(delta))
            if target != observer and distance <= DETECTION_RANGE_M \
                    and axis @ delta / distance >= math.cos(math.radians(60.0)):
                expected.add(target)
        assert {d.target for d in seen if d.observer == observer} == expected, observer


def test_detection_ranges_carry_their_stated_noise() -> None:
    rng = np.random.default_rng(4)
    positions = np.array([[0.0, 0.0, 2.0], [3.0, 0.0, 2.0]])
    quaternions = np.tile(LEVEL, (2, 1))
    ratios = [emulate_detections(positions, quaternions, 120.0, rng=rng)[0].distance_m / 3.0
              for _ in range(2000)]
    assert np.mean(ratios) == pytest.approx(1.0, abs=0.01)
    assert np.std(ratios) == pytest.approx(0.1, abs=0.01)


def _line() -> FormationSpec:
    """0 -> 1 the only edge out of 0; 2 is no neighbour of 0 (it measures 1 only)."""
    positions = np.array([[0.0, 0.0, 2.0], [2.0, 0.0, 2.0], [1.0, 1.0, 2.0]])
    edges = np.array([[0, 1], [1, 0], [2, 1], [1, 2]])
    return FormationSpec((0, 1, 2), positions, np.zeros(3), edges, "line")


@pytest.fixture(scope="module")
def avoiding_nmpc() -> BearingNmpc:
    return BearingNmpc(NmpcConfig(collision_avoidance=True))


def _core(nmpc: BearingNmpc) -> AgentCore:
    core = AgentCore(0, VehicleParams(), AgentCoreConfig(d_hat_mode=DHatMode.SHAPE), nmpc)
    nmpc.reset()
    core.set_reference(reference_from_spec(_line()))
    core.on_state(VehicleState(NOW_S, LEVEL, np.zeros(3), np.zeros(3)))
    core.on_own_bearings([1], np.array([[1.0, 0.0, 0.0]]), NOW_S)
    return core


def test_a_detected_range_is_d_hat_and_a_detected_stranger_is_guarded(
        avoiding_nmpc: BearingNmpc) -> None:
    core = _core(avoiding_nmpc)
    assert core.step(NOW_S).mode is StepMode.FLYING
    assert core.slot_assignment["own"] == [(1, 2.0)]  # the desired distance
    assert core.slot_assignment["guarded"] == []  # no shape, nothing detected
    stranger = np.array([1.0, 1.0, 0.0]) / math.sqrt(2.0)
    core.on_detections([1, 2], np.array([[1.0, 0.0, 0.0], stranger]), [1.3, 0.9], NOW_S)
    assert core.step(NOW_S).mode is StepMode.FLYING
    assert core.slot_assignment["own"] == [(1, 1.3)]
    assert core.slot_assignment["guarded"] == [(2, 0.9)]
    core.on_detections([2], np.array([[1.0, 0.0, 0.0]]), [0.5], NOW_S - 1.0)  # stale: none
    assert core.step(NOW_S).mode is StepMode.FLYING
    assert core.slot_assignment["guarded"] == []


def test_the_range_a_neighbours_camera_measured_is_used_both_ways(
        avoiding_nmpc: BearingNmpc) -> None:
    """0 does not see 1, but 1's camera sees 0 and shares the range."""
    core = _core(avoiding_nmpc)
    ahead = np.array([1.0, 0.0, 0.0])
    core.on_neighbour_detections(1, {0: (-ahead, 1.6, NOW_S), 2: (ahead, 4.0, NOW_S)})
    assert core.step(NOW_S).mode is StepMode.FLYING
    assert core.slot_assignment["own"] == [(1, 1.6)]
    core.on_neighbour_detections(1, {0: (-ahead, math.nan, NOW_S)})  # refused, the last kept
    core.step(NOW_S)
    assert core.slot_assignment["own"] == [(1, 1.6)]


def test_camera_detections_need_a_camera(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="fov_deg"):
        CampaignConfig(camera_detections=True)
    assert CampaignConfig(fov_deg=120.0, camera_detections=True).factors()["camera_detections"]
    command = [sys.executable, "-m", "launcher", "fly", "--formation", "fig4-3", "--duration",
               "1", "--camera-detections", "on"]
    bad = subprocess.run(command, capture_output=True, text=True, timeout=120)
    assert bad.returncode == 2 and "--fov-deg" in bad.stdout + bad.stderr
    out = tmp_path / "fly.json"
    good = subprocess.run(command + ["--fov-deg", "120", "--bearing-frame", "body",
                                     "--collision-avoidance", "on", "--json", str(out)],
                          capture_output=True, text=True, timeout=300)
    assert good.returncode in (0, 1), good.stdout + good.stderr
    assert json.loads(out.read_text())["config"]["camera_detections"] is True
    sim = subprocess.run([sys.executable, "-m", "launcher", "sim", "--camera-detections", "on",
                          "--duration", "0.1"], capture_output=True, text=True, timeout=120)
    assert sim.returncode == 2 and "--fov-deg" in sim.stdout + sim.stderr


def test_a_relayed_detection_places_the_vehicle_a_third_camera_sees() -> None:
    """CameraDetections.relayed_offsets against the world geometry: observer k sees i and j;
    the offset of j from i in i's yaw frame is Rz(psi_i)^T (p_j - p_i), whatever the yaws."""
    from agent.detections import CameraDetections
    from formation.quaternion import rot_z

    rng = np.random.default_rng(7)
    for _ in range(20):
        p_i, p_j, p_k = rng.normal(0.0, 2.0, (3, 3))
        psi_i, psi_k = rng.uniform(-math.pi, math.pi, 2)
        seen_by_k = {}
        for target, p in ((0, p_i), (2, p_j)):
            delta_yaw_k = rot_z(psi_k).T @ (p - p_k)
            distance = float(np.linalg.norm(delta_yaw_k))
            seen_by_k[target] = (delta_yaw_k / distance, distance, NOW_S)
        detections = CameraDetections(max_age_s=0.3)
        detections.add_observer(1, 0, seen_by_k)
        offsets = detections.relayed_offsets(0, {1: float(psi_k - psi_i)}, NOW_S)
        assert set(offsets) == {2}
        offset, sigma = offsets[2]
        assert np.allclose(offset, rot_z(psi_i).T @ (p_j - p_i), atol=1e-9)
        assert sigma == pytest.approx(0.1 * math.hypot(seen_by_k[0][1], seen_by_k[2][1]))
        assert detections.range_of(1, NOW_S) == pytest.approx(seen_by_k[0][1])
        assert detections.relayed_offsets(0, {}, NOW_S) == {}  # no relative yaw: nothing
        assert detections.relayed_offsets(0, {1: 0.0}, NOW_S + 1.0) == {}  # stale


def test_a_vehicle_only_a_third_camera_sees_is_guarded(avoiding_nmpc: BearingNmpc) -> None:
    """0 sees only 1 (ahead, 2 m); 1's camera sees 0 behind it and 2 beside 0; 0 guards 2 at
    the relayed distance less two standard deviations (never below half of it), once it has
    1's yaw (the relative yaw)."""
    core = _core(avoiding_nmpc)
    behind, left = np.array([-1.0, 0.0, 0.0]), np.array([-2.0, 0.6, 0.0])
    relay = {0: (behind, 2.0, NOW_S), 2: (left / np.linalg.norm(left), float(np.linalg.norm(left)),
                                         NOW_S)}
    core.on_neighbour_detections(1, relay)
    core.step(NOW_S)
    assert core.slot_assignment["guarded"] == []  # 1's yaw unknown: the relay cannot turn
    core.on_neighbour_yaw(1, 0.0, NOW_S)
    core.step(NOW_S)
    guarded = core.slot_assignment["guarded"]
    sigma = 0.1 * math.hypot(2.0, float(np.linalg.norm(left)))  # the two ranges' errors
    expected = max(0.6 - 2.0 * sigma, 0.3)  # 0.6 m away, guarded two sigmas short of it
    assert [j for j, _ in guarded] == [2] and guarded[0][1] == pytest.approx(expected)


def test_clearance_velocity_pushes_horizontally_away_and_is_capped() -> None:
    ahead, up_left = np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.6, 0.8])
    assert np.all(clearance_velocity([(ahead, 1.3)], 1.2) == 0.0)  # outside the radius
    push = clearance_velocity([(ahead, 1.0)], 1.2)
    assert push == pytest.approx([-CLEARANCE_GAIN_1_S * 0.2, 0.0, 0.0])
    sideways = clearance_velocity([(up_left, 1.1)], 1.2)  # never down: horizontal only
    assert sideways[2] == 0.0 and sideways[1] < 0.0 and sideways[0] == pytest.approx(0.0)
    close = clearance_velocity([(ahead, 0.1), (-up_left, 0.2)], 1.2)
    assert float(np.linalg.norm(close)) == pytest.approx(CLEARANCE_SPEED_M_S)


def _hold_flight(nmpc: BearingNmpc, detect: bool) -> float:
    """Agent 0 holds (no bearing of its neighbour) 0.8 m behind vehicle 2, which hovers in
    its cone; flown 3 s in the simulated world on the core's hold commands, its camera's
    detections fed back (true ranges). Returns the final distance between the two."""
    swarm = SimulatedSwarm(VehicleParams(), 3, physics_dt_s=5e-3, noise=False)
    swarm.reset_hover(np.array([[0.0, 0.0, 5.0], [9.0, 9.0, 5.0], [0.8, 0.0, 5.0]]), np.zeros(3))
    core = AgentCore(0, VehicleParams(), AgentCoreConfig(d_hat_mode=DHatMode.SHAPE), nmpc)
    core.set_reference(reference_from_spec(_line()))
    for _ in range(150):
        state = swarm.sensed_state(0)
        core.on_state(state)
        if detect:
            seen = emulate_detections(swarm.positions_world, swarm.quaternions, 120.0,
                                      range_noise=0.0, observers=np.array([0]))
            bearings = np.array([d.bearing_body for d in seen]).reshape(-1, 3)
            core.on_detections([d.target for d in seen], bearings,
                               [d.distance_m for d in seen], state.stamp_s)
        step = core.step(state.stamp_s)
        assert step.mode is StepMode.HOLD
        swarm.command_thrust_rates(0, step.thrust_rates)
        swarm.advance(0.02)
    return float(np.linalg.norm(swarm.positions_world[2] - swarm.positions_world[0]))


def test_a_hold_backs_away_from_what_its_camera_detects(avoiding_nmpc: BearingNmpc) -> None:
    """A hold for want of data brakes to rest; with collision avoidance on and a vehicle
    detected within 2 d_min (1.2 m), it backs away from it instead, slowing as it nears 2 d_min
    (docs/math.md item 21 (d)); it does not fly on. Without the detection it stays put."""
    assert _hold_flight(avoiding_nmpc, detect=False) == pytest.approx(0.8, abs=0.05)
    assert 1.1 < _hold_flight(avoiding_nmpc, detect=True) < 1.5  # the loops lag: 1.34 m

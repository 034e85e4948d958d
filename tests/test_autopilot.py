"""Arena autopilot on a simulated point-mass formation moved exactly by (12)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from formation.quaternion import rot_z
from formation.spec import load_formation, resolve_formation
from formation.trivial import TrivialMotion, formation_scale, map_trivial_motion
from groundstation.autopilot import (
    ArenaAutopilot,
    ArenaConfig,
    default_arena_path,
    load_arena,
    wall_speed_limit,
)

DT = 1.0 / 20.0


def start_positions(name: str = "fig4-4", scale: float = 1.6, centre=(0.5, -0.5, 1.6)):
    spec = load_formation(resolve_formation(name))
    p = spec.positions - spec.positions.mean(axis=0)
    p *= scale / formation_scale(p)
    return p + np.asarray(centre)


def fly(autopilot: ArenaAutopilot, positions: np.ndarray, pilot: TrivialMotion,
        seconds: float) -> tuple[np.ndarray, list[bool], float]:
    """Integrate each agent with its (12) velocity: final positions, holds, worst overshoot."""
    yaws = np.zeros(len(positions))
    holds, worst = [], 0.0
    config = autopilot.config
    for _ in range(int(seconds / DT)):
        motion, hold = autopilot.update(positions, pilot)
        holds.append(hold)
        velocities_yaw, yaw_rates = map_trivial_motion(motion, positions, yaws)
        positions = positions + DT * np.array(
            [rot_z(psi) @ v for v, psi in zip(velocities_yaw, yaws)])
        yaws = yaws + DT * yaw_rates
        over = np.maximum(positions - config.inner_max, config.inner_min - positions)
        worst = max(worst, float(over.max()))
    return positions, holds, worst


def test_shipped_arena_is_the_papers_4x6x4_box():
    config = load_arena(default_arena_path())
    assert np.subtract(config.box_max_m, config.box_min_m).tolist() == [4.0, 6.0, 4.0]
    assert config.drives == {"vx", "vz", "scale_rate"} and config.scale_m == 1.0


def test_scale_and_centre_converge_to_the_set_points():
    autopilot = ArenaAutopilot(load_arena(default_arena_path()))
    positions, holds, _ = fly(autopilot, start_positions(), TrivialMotion(), 15.0)
    assert not any(holds)
    assert formation_scale(positions) == pytest.approx(1.0, abs=0.01)
    centroid = positions.mean(axis=0)
    assert centroid[0] == pytest.approx(0.0, abs=0.01)
    assert centroid[2] == pytest.approx(2.0, abs=0.01)
    assert centroid[1] == pytest.approx(-0.5, abs=1e-9)   # vy is the pilot's: untouched


@pytest.mark.parametrize("axis", [0, 1, 2])
@pytest.mark.parametrize("sign", [1.0, -1.0])
def test_steady_pilot_push_stays_inside_the_margin(axis, sign):
    """vy is pilot-kept, vx and vz autopilot-driven; a 2.5 m/s push with 45 deg/s yaw."""
    autopilot = ArenaAutopilot(load_arena(default_arena_path()))
    push = [0.0, 0.0, 0.0]
    push[axis] = sign * 2.5
    pilot = TrivialMotion((push[0], push[1], push[2]), math.radians(45.0), 0.5)
    positions, holds, worst = fly(autopilot, start_positions(), pilot, 30.0)
    assert not any(holds)
    assert worst <= 0.0
    config = autopilot.config
    gap_to_wall = config.inner_max[axis] - positions[:, axis].max() if sign > 0 \
        else positions[:, axis].min() - config.inner_min[axis]
    if axis == 1:   # the pilot's axis: pushed close to the wall, stopped at the standoff
        assert config.standoff_m - 0.01 < gap_to_wall < config.standoff_m + 0.3
    else:           # driven axes ignore the pilot: the centroid stays at the set point
        assert positions.mean(axis=0)[axis] == pytest.approx(config.centre_m[axis], abs=0.02)

def test_pilot_expanding_on_a_kept_scale_axis_is_stopped_before_the_margin():
    config = ArenaConfig(drives=frozenset({"vx", "vz"}))
    positions, holds, worst = fly(ArenaAutopilot(config), start_positions(),
                                  TrivialMotion((0.0, 2.0, 0.0), 0.0, 0.5), 30.0)
    assert not any(holds) and worst <= 0.0
    assert formation_scale(positions) > 1.6


def test_leaving_the_safety_margin_triggers_hold():
    autopilot = ArenaAutopilot(ArenaConfig())
    positions = start_positions(centre=(0.0, 0.0, 2.0))
    assert not autopilot.update(positions, TrivialMotion())[1]
    positions[2] = [0.0, 2.75, 2.0]    # 0.25 m from the y wall, inside the 0.3 m margin
    motion, hold = autopilot.update(positions, TrivialMotion((0.0, 1.0, 0.0)))
    assert hold and motion == TrivialMotion()
    positions[2] = [0.0, 0.0, -0.1]
    assert autopilot.update(positions, TrivialMotion())[1]


@pytest.mark.parametrize("clearance", [0.05, 0.5, 1.5, 4.0])
def test_the_wall_speed_limit_stops_a_lagging_formation_at_the_line(clearance):
    """Flown on for the lag and then braked at the assumed deceleration, a formation at the
    limit covers exactly the clearance (integrated in small steps, not from the formula)."""
    brake, lag, dt = 4.0, 0.3, 1e-5
    v = wall_speed_limit(clearance, brake, lag)
    covered, t, speed = 0.0, 0.0, v
    while speed > 0.0:
        covered += speed * dt
        t += dt
        if t > lag:
            speed -= brake * dt
    assert covered == pytest.approx(clearance, rel=1e-3)
    assert wall_speed_limit(0.0, brake, lag) == 0.0 and wall_speed_limit(-0.1, brake, lag) == 0.0


def test_a_dash_toward_a_wall_is_capped_by_the_clearance_left():
    """A 2.5 m/s pilot push toward +y: with room it passes (but for the linear band), and
    closer to the wall it is cut to the speed the formation can stop from."""
    autopilot = ArenaAutopilot(load_arena(default_arena_path()))
    dash = TrivialMotion((0.0, 2.5, 0.0), 0.0, 0.0)
    far = start_positions(centre=(0.0, -1.0, 2.0))
    near = start_positions(centre=(0.0, 1.0, 2.0))
    fast = autopilot.update(far, dash)[0].velocity_world[1]
    slow = autopilot.update(near, dash)[0].velocity_world[1]
    config = autopilot.config
    clearance = config.stop_max[1] - (near[:, 1].mean()
                                      + np.max(np.linalg.norm(near - near.mean(0), axis=1)))
    assert fast == pytest.approx(2.5)
    assert slow == pytest.approx(min(2.5 * clearance / config.push_back_distance_m,
                                     wall_speed_limit(clearance, config.brake_m_s2,
                                                      config.response_lag_s)))
    assert slow < 2.0

"""A decentralised flight in lock-step: the simulator, and one AgentCore per vehicle.

No processes, no Zenoh, no wall clock. Every agent sees only what its process would see: its
own noisy bearings, its own vehicle's sensed state, its neighbours' published yaws and
bearings; its vehicle gets what its process would send (thrust and body rates, through the
one clamp: agent/command.py). Every error reported here comes from the true simulated state.
One study factor departs from that: with the authors' inner loop (FlightSetup.velocity_loop
"authors" or "authors-784aa3c") the rigidity baseline's velocity setpoint goes to the
vehicle's own velocity mode, flown by their loop at the inner-loop rate, as their model
feeds its velocity mode (apply_command); the NMPC's thrust and rates are unchanged.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from functools import partial
from typing import TYPE_CHECKING

import numpy as np

from agent.command import CommandGate
from agent.core import AgentCore, AgentCoreConfig, ControlStep
from agent.modes import DHatMode
from agent.reference import reference_from_spec
from formation.metrics import error_to_angle_deg, final_error, frame_error, time_to_threshold
from formation.quaternion import cos_tilt
from formation.spec import FormationSpec
from formation.trivial import TrivialMotion, closest_pair, formation_scale
from formation.types import VelocityYawRate
from formation.vehicle import VehicleParams
from simulator.modes import VelocityLoop
from simulator.sensors import (
    DETECTION_RANGE_NOISE,
    by_observer,
    emulate_bearings,
    emulate_detections,
)
from simulator.world import SimulatedSwarm
from simulator.yaw_bias import apply_yaw_bias

if TYPE_CHECKING:
    from agent.nmpc import BearingNmpc


@dataclass(frozen=True)
class FlightSetup:
    controller: str = "mpc"
    duration_s: float = 10.0
    control_rate_hz: float = 50.0
    seed: int = 0
    noise: bool = True
    noise_shape: str = "gaussian"
    """'gaussian' (VehicleParams' noise values are standard deviations) or 'uniform' (they
    are full widths of uniform noise, the authors' model): simulator.sensors.draw_noise."""
    bearing_frame: str = "yaw"
    physics_dt_s: float = 1e-3
    inner_loop_hz: float = 200.0
    velocity_loop: str = "project"
    """simulator.modes.VelocityLoop: 'project' (the baseline's velocity is converted in the
    agent by formation/cascade.py, the controller contract) or 'authors' / 'authors-784aa3c'
    (the velocity goes to the simulated vehicle's velocity mode, flown by the authors' loop,
    simulator/authors_loop.py)."""
    sample_rate_hz: float = 10.0
    yaw_bias_deg: tuple[float, ...] = ()
    """Per-agent yaw-estimate bias; empty for none."""
    motion: TrivialMotion = field(default_factory=TrivialMotion)
    core: AgentCoreConfig = field(default_factory=AgentCoreConfig)
    radio_delay_s: float = 0.0
    """One-way delay of every message on the radio: own bearings (mocap) and neighbours' yaws
    arrive this late, neighbours' bearings (relayed own bearings) twice as late; the vehicle's
    state is onboard (undelayed)."""
    measured_scale: bool = True
    """Every agent gets the formation's scale s_F from the true positions, over the radio, as
    the ground station sends it from the mocap in MotionRef.scale_m (the NMPC's d_hat)."""
    ranging: bool = False
    """Every agent gets its true distance to, and the true velocity of, every other agent
    over the radio, as the mocap would give them (AgentCore.on_ranges: DHatMode.MEASURED's
    d_hat, the separation constraint's neighbour velocities)."""
    ranging_velocities: bool = True
    """With ranging: the true velocities too (False: distances only, for an ablation)."""
    share_plans: bool = False
    """Every agent's NMPC plan goes to every other agent over the radio at PLAN_RATE_HZ,
    as agent/<id>/trajectory does (AgentCore.on_neighbour_plan: the separation
    constraint's neighbour velocities where none is measured)."""
    fov_deg: float | None = None
    """The camera cone (full angle about body +x; simulator/sensors.py): a neighbour outside
    it gives no bearing. None: 360 deg."""
    camera_detections: bool = False
    """With fov_deg: every agent's camera also reports each vehicle inside its cone (not only
    its out-neighbours), with a range from its apparent size (simulator.sensors.
    emulate_detections, AgentCore.on_detections), over the radio like its bearings; drawn
    from its own generator, so the bearings' noise is the same with and without it."""
    neighbour_loss: float = 0.0
    """Probability that a neighbour's message (its yaw and bearings, one packet per
    publisher, receiver and control step) is lost; drawn from its own generator seeded by
    `seed`, so the sensor noise's stream is the same with and without loss."""
    prephase_s: float = 0.0
    """Seconds flown towards `run_flight`'s `prephase` formation before the target switches
    to `desired` (the authors' MultiQuadInit.m: 1 s at the start positions); the error
    series, its times and duration_s count from the switch."""

    def with_prediction(self, d_hat: str, neighbour_plans: bool) -> FlightSetup:
        """This setup with the NMPC's neighbour prediction of `formation fly / montecarlo
        --d-hat D --neighbour-plans on|off`: d_hat from D (desired, measured: every agent
        also gets its true ranges, or shape: AgentCoreConfig.d_hat_mode), and with plans on
        every agent shares its plan and predicts its neighbours with theirs."""
        return replace(self, core=replace(self.core, d_hat_mode=DHatMode(d_hat),
                                          neighbour_plans=neighbour_plans),
                       ranging=d_hat == DHatMode.MEASURED, share_plans=neighbour_plans)


@dataclass
class FlightResult:
    times_s: np.ndarray
    errors: np.ndarray
    """Normalised bearing error (true state) at sample_rate_hz."""
    solve_ms: np.ndarray
    failure: str | None = None
    """None, 'crash', 'non_finite' or 'controller_error: ...'."""
    fallbacks: int = 0
    """Agent steps flown on a fallback (ControlStep.is_fallback)."""
    final_positions: np.ndarray | None = None
    final_yaws_rad: np.ndarray | None = None
    lowest_z_m: float = float("nan")
    """Lowest true altitude of any vehicle at any control step."""
    peak_speed_m_s: float = 0.0
    """Highest true speed of any vehicle at any control step (pre-phase included)."""
    peak_tilt_deg: float = 0.0
    """Highest true tilt (body z from world z) of any vehicle at any control step."""
    min_pair_distance_m: float = float("inf")
    """Smallest true distance between any two vehicles at any control step."""
    out_of_view_share: float = 0.0
    """Share of the edges' bearings the camera did not see (outside fov_deg), over every
    control step of the scored flight."""
    collisions: list[tuple[float, int, int]] = field(default_factory=list)
    """(time s, id, id) of every vehicle-vehicle contact the simulator counted (closer than
    two arm lengths, simulator/world.py), time from the start of the scored flight."""

    @property
    def final_error(self) -> float:
        """formation.metrics.final_error (mean over the last second); nan if no samples."""
        error = final_error(self.times_s, self.errors)
        return float("nan") if error is None else error

    @property
    def final_error_deg(self) -> float:
        return float(error_to_angle_deg(self.final_error))

    @property
    def time_to_5deg(self) -> float | None:
        return time_to_threshold(self.times_s, self.errors)

    def error_at(self, t_s: float) -> float:
        k = int(np.argmin(np.abs(self.times_s - t_s)))
        return float(self.errors[k])


PLAN_RATE_HZ = 10.0
"""How often each agent publishes its plan (agent.process.AgentConfig.trajectory_hz)."""
StepObserver = Callable[[SimulatedSwarm, list[AgentCore]], None]
"""Called after every control step's commands (a study's trace; it must not change them)."""

NmpcFactory = Callable[[int], "BearingNmpc"]
"""Given an agent index, return a BearingNmpc (reset) for it; may reuse instances."""


def make_cores(desired: FormationSpec, setup: FlightSetup, params: VehicleParams,
               nmpc_factory: NmpcFactory | None) -> list[AgentCore]:
    core_config = replace(setup.core, controller=setup.controller)
    reference = reference_from_spec(desired)
    cores = []
    for index, agent_id in enumerate(desired.ids):
        nmpc = nmpc_factory(index) if setup.controller == "mpc" and nmpc_factory else None
        core = AgentCore(agent_id, params, core_config, nmpc)
        core.set_reference(reference)
        core.set_motion(setup.motion)
        cores.append(core)
    return cores


class Radio:
    """A delay line: what is sent at t is delivered at t + delay_s (in order, nothing lost)."""

    def __init__(self, delay_s: float) -> None:
        self.delay_s = delay_s
        self._queue: deque[tuple[float, Callable[[], None]]] = deque()

    def send(self, now_s: float, deliver: Callable[[], None]) -> None:
        self._queue.append((now_s + self.delay_s, deliver))

    def deliver_due(self, now_s: float) -> None:
        while self._queue and self._queue[0][0] <= now_s + 1e-9:
            self._queue.popleft()[1]()


def deliver_measurements(cores: list[AgentCore], swarm: SimulatedSwarm, desired: FormationSpec,
                         setup: FlightSetup, params: VehicleParams,
                         rng: np.random.Generator, radio: Radio | None = None,
                         loss_rng: np.random.Generator | None = None,
                         detection_rng: np.random.Generator | None = None) -> int:
    """Feed every core what its process would receive at this instant; returns how many
    edges' bearings the camera did not see. With a `loss_rng`, each neighbour message is
    lost with probability setup.neighbour_loss."""
    now = swarm.time_s
    radio = radio or Radio(0.0)
    biases = np.radians(np.asarray(setup.yaw_bias_deg or [0.0] * desired.n, float))
    for index, (core, sensed) in enumerate(zip(cores, swarm.sensed_states(), strict=True)):
        core.on_state(apply_yaw_bias(sensed, float(biases[index])))
    measurements = emulate_bearings(
        swarm.positions_world, swarm.quaternions, desired.edges, frame=setup.bearing_frame,
        noise_sigma=params.noise_bearing if setup.noise else 0.0, fov_deg=setup.fov_deg,
        rng=rng, stamp_s=now, noise_shape=setup.noise_shape)
    own_of = by_observer(measurements)
    for index, core in enumerate(cores):
        own = own_of.get(index, [])
        radio.send(now, partial(core.on_own_bearings, [desired.ids[m.target] for m in own],
                                np.array([m.bearing for m in own]).reshape(-1, 3), now,
                                setup.bearing_frame))
    if setup.camera_detections:
        deliver_detections(cores, swarm, desired, setup, params, radio,
                           detection_rng or np.random.default_rng(setup.seed))
    if setup.ranging:
        positions, velocities = swarm.positions_world, swarm.velocities_world
        for index, core in enumerate(cores):
            gaps = np.linalg.norm(positions - positions[index], axis=1)
            others = [j for j in range(desired.n) if j != index]
            radio.send(now, partial(core.on_ranges,
                                    {desired.ids[j]: float(gaps[j]) for j in others}, now,
                                    {desired.ids[j]: velocities[j] for j in others}
                                    if setup.ranging_velocities else None))
    if setup.measured_scale:
        scale = float(formation_scale(swarm.positions_world))
        for core in cores:
            radio.send(now, partial(core.set_motion, setup.motion, scale))
    radio.deliver_due(now)
    for index, publisher in enumerate(cores):
        published = publisher.fresh_own_bearings(now)
        targets = sorted(published)
        yaw = publisher.own_yaw()
        stamps = publisher.bearing_stamps(targets)
        bearings = np.array([published[j] for j in targets]).reshape(-1, 3)
        lost = (loss_rng.random(len(cores)) < setup.neighbour_loss if loss_rng is not None
                else None)
        seen = publisher.detections.fresh(now) if setup.camera_detections else None
        for other, core in enumerate(cores):
            if other == index or (lost is not None and lost[other]):
                continue
            radio.send(now, partial(core.on_neighbour_yaw, publisher.agent_id, yaw, now))
            radio.send(now, partial(core.on_neighbour_bearings, publisher.agent_id, targets,
                                    bearings, stamps))
            if seen is not None:
                radio.send(now, partial(core.on_neighbour_detections, publisher.agent_id, seen))
    if radio.delay_s == 0.0:
        radio.deliver_due(now)
    return len(desired.edges) - len(measurements)


def deliver_detections(cores: list[AgentCore], swarm: SimulatedSwarm, desired: FormationSpec,
                       setup: FlightSetup, params: VehicleParams, radio: Radio,
                       rng: np.random.Generator) -> None:
    """Each camera's detections of every vehicle in its cone (FlightSetup.camera_detections;
    without a camera there is nothing to detect with)."""
    if setup.fov_deg is None:
        return
    now = swarm.time_s
    detections = emulate_detections(
        swarm.positions_world, swarm.quaternions, setup.fov_deg,
        noise_sigma=params.noise_bearing if setup.noise else 0.0,
        range_noise=DETECTION_RANGE_NOISE if setup.noise else 0.0, rng=rng, stamp_s=now)
    seen_by = by_observer(detections)
    for index, core in enumerate(cores):
        seen = seen_by.get(index, [])
        radio.send(now, partial(core.on_detections, [desired.ids[d.target] for d in seen],
                                np.array([d.bearing_body for d in seen]).reshape(-1, 3),
                                [d.distance_m for d in seen], now))


def apply_command(swarm: SimulatedSwarm, index: int, step: ControlStep, gate: CommandGate
                  ) -> None:
    """The vehicle command through the one clamp, to the simulated rate loop, as the agent
    process sends it to its vehicle (agent/command.py). Under the authors' inner loop
    (swarm.velocity_loop not 'project') a rigidity step's velocity setpoint goes to the
    vehicle's velocity mode instead (unbounded, as theirs; a non-finite one becomes a zero
    velocity and yaw rate); holds and the NMPC still send thrust and rates."""
    command = step.velocity_yaw_rate
    if command is not None and swarm.velocity_loop is not VelocityLoop.PROJECT:
        if not (np.all(np.isfinite(command.velocity_yaw_m_s))
                and np.isfinite(command.yaw_rate_rad_s)):
            command = VelocityYawRate(np.zeros(3), 0.0)
        swarm.command_velocity_yaw_rate(index, command)
        return
    swarm.command_thrust_rates(index, gate(step.thrust_rates))


def true_error(swarm: SimulatedSwarm, desired: FormationSpec, desired_bearings: np.ndarray
               ) -> float:
    error = frame_error(desired.ids, swarm.positions_world, swarm.yaws_rad, desired.ids,
                        desired.edges, desired_bearings)
    return float("nan") if error is None else error


class Extremes:
    """Peak speed, peak tilt and minimum pair distance over a flight's control steps."""

    def __init__(self) -> None:
        self.speed, self.tilt_cos, self.gap = 0.0, 1.0, float("inf")

    def update(self, swarm: SimulatedSwarm) -> None:
        self.speed = max(self.speed, float(np.max(np.linalg.norm(swarm.velocities_world,
                                                                   axis=1))))
        self.tilt_cos = min(self.tilt_cos, float(np.min(cos_tilt(swarm.quaternions))))
        self.gap = min(self.gap, closest_pair(swarm.positions_world)[0])

    @property
    def tilt_deg(self) -> float:
        return float(np.degrees(np.arccos(np.clip(self.tilt_cos, -1.0, 1.0))))


def share_plan(cores: list[AgentCore], index: int, step: ControlStep, now_s: float,
               radio: Radio) -> None:
    """Send agent `index`'s plan to every other agent, as agent/<id>/trajectory."""
    if step.predicted_positions_yaw is None:
        return
    publisher = cores[index]
    for other, core in enumerate(cores):
        if other != index:
            radio.send(now_s, partial(core.on_neighbour_plan, publisher.agent_id,
                                      step.predicted_positions_yaw, publisher.own_yaw(),
                                      now_s + radio.delay_s))


def run_flight(desired: FormationSpec, start_positions: np.ndarray, start_yaws: np.ndarray,
               setup: FlightSetup, params: VehicleParams | None = None,
               nmpc_factory: NmpcFactory | None = None,
               prephase: FormationSpec | None = None,
               on_step: StepObserver | None = None,
               switches: Sequence[tuple[float, FormationSpec]] = ()) -> FlightResult:
    """Fly `desired` from the given start; returns the true-state error series. With a
    `prephase` formation and setup.prephase_s > 0 the agents first fly towards it. Each of
    `switches` (t_s, formation), same agents, replaces the formation t_s after the start, as
    a ground station's formation change does; the errors from then on are against it."""
    params = params or VehicleParams()
    rng = np.random.default_rng(setup.seed + 7919)
    swarm = SimulatedSwarm(params, desired.n, physics_dt_s=setup.physics_dt_s,
                           inner_loop_hz=setup.inner_loop_hz, seed=setup.seed,
                           noise=setup.noise, noise_shape=setup.noise_shape,
                           velocity_loop=setup.velocity_loop)
    start_positions = np.asarray(start_positions, float).reshape(desired.n, 3)
    swarm.reset_hover(start_positions, np.asarray(start_yaws, float))
    pre_steps = int(round(setup.prephase_s * setup.control_rate_hz)) if prephase else 0
    cores = make_cores(prephase if prephase and pre_steps else desired, setup, params,
                       nmpc_factory)
    desired_bearings = desired.desired_bearings()
    control_dt = 1.0 / setup.control_rate_hz
    steps = int(round(setup.duration_s * setup.control_rate_hz))
    sample_every = max(int(round(setup.control_rate_hz / setup.sample_rate_hz)), 1)
    times, errors, solve_ms = [], [], []
    if not pre_steps:
        times, errors = [0.0], [true_error(swarm, desired, desired_bearings)]
    failure, fallbacks = None, 0
    lowest_z = float(np.min(start_positions[:, 2])) if len(start_positions) else float("nan")
    radio = Radio(setup.radio_delay_s)
    loss_rng = (np.random.default_rng([setup.seed, 104729]) if setup.neighbour_loss > 0.0
                else None)
    detection_rng = np.random.default_rng([setup.seed, 1019]) if setup.camera_detections \
        else None
    gates = [CommandGate(params) for _ in cores]
    extremes = Extremes()
    extremes.update(swarm)
    view_counts = np.zeros(2)
    plan_every = max(int(round(setup.control_rate_hz / PLAN_RATE_HZ)), 1)
    switch_at = {int(round(t_s * setup.control_rate_hz)): spec for t_s, spec in switches}
    for k in range(1 - pre_steps, steps + 1):
        if k in switch_at:
            desired = switch_at[k]
            desired_bearings = desired.desired_bearings()
            for core in cores:
                core.set_reference(reference_from_spec(desired, version=2 + k))
        if k == 1 and pre_steps:
            reference = reference_from_spec(desired)
            for core in cores:
                core.set_reference(reference)
        unseen = deliver_measurements(cores, swarm, desired, setup, params, rng, radio,
                                      loss_rng, detection_rng)
        if k > 0:
            view_counts += (unseen, len(desired.edges))
        try:
            for index, core in enumerate(cores):
                step = core.step(swarm.time_s)
                solve_ms.append(step.solve_ms)
                fallbacks += step.is_fallback
                apply_command(swarm, index, step, gates[index])
                if setup.share_plans and k % plan_every == 0:
                    share_plan(cores, index, step, swarm.time_s, radio)
        except Exception as exc:  # noqa: BLE001 - a campaign records, never dies
            failure = f"controller_error: {type(exc).__name__}: {exc}"
            break
        if on_step is not None:
            on_step(swarm, cores)
        swarm.advance(control_dt)
        if not np.all(np.isfinite(swarm.positions_world)):
            failure = "non_finite"
            break
        if np.any(swarm.crashed()):
            failure = "crash"
            break
        lowest_z = min(lowest_z, float(swarm.positions_world[:, 2].min()))
        extremes.update(swarm)
        if k == 0:
            times, errors = [0.0], [true_error(swarm, desired, desired_bearings)]
        if k > 0 and k % sample_every == 0:
            times.append(k * control_dt)
            errors.append(true_error(swarm, desired, desired_bearings))
    if not times:  # failed during the pre-phase
        times, errors = [0.0], [true_error(swarm, desired, desired_bearings)]
    pre_s = pre_steps * control_dt
    collisions = [(round(c.time_s - pre_s, 3), desired.ids[c.a], desired.ids[c.b])
                  for c in swarm.contacts()]
    return FlightResult(np.array(times), np.array(errors), np.array(solve_ms), failure,
                        fallbacks, swarm.positions_world.copy(), swarm.yaws_rad.copy(), lowest_z,
                        extremes.speed, extremes.tilt_deg, extremes.gap,
                        float(view_counts[0] / max(view_counts[1], 1.0)), collisions)

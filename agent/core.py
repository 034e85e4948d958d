"""AgentCore: the one piece of agent logic.

The agent process, `formation fly` and the Monte Carlo all run this class; they differ only in
where its inputs come from (Zenoh, or the in-process simulator) and where its commands go.
It holds the latest data, estimates relative yaw, zeroes stale measurements, runs the chosen
controller and falls back to a level hover when nothing usable is left.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Generic, TypeGuard, TypeVar

import numpy as np

from agent.bearing_age import (
    OwnMotionHistory,
    bearing_brought_to_now,
    observed_bearing_brought_to_now,
)
from agent.detections import CameraDetections, guard_distance
from agent.fallback import braking_hover_command, clearance_velocity, level_hover_command
from agent.modes import DHatMode, FovSearch, HoldReason, SolverStatus, StepMode
from agent.neighbour_plans import NeighbourPlans
from agent.reference import FormationReference
from agent.relative_yaw import relative_yaw_from_mutual_bearings
from agent.rigidity_controller import ObservedBearing, RigidityConfig, rigidity_command
from agent.shape_estimate import shape_positions
from formation.bearings import body_to_yaw_frame
from formation.cascade import velocity_to_thrust_rates
from formation.quaternion import cos_tilt, rot_z, wrap_angle, yaw_from_quaternion
from formation.trivial import TrivialMotion, agent_velocity_world
from formation.types import ThrustRates, VehicleState, VelocityYawRate
from formation.vehicle import VehicleParams

if TYPE_CHECKING:
    from agent.nmpc import BearingNmpc, ObservedSlots

CONTROLLERS = ("mpc", "rigidity")
T = TypeVar("T")


@dataclass(frozen=True)
class AgentCoreConfig:
    controller: str = "mpc"
    max_measurement_age_s: float = 0.3
    """Older bearings (own or neighbours') get weight 0."""
    max_yaw_age_s: float = 0.5
    """Older neighbour yaws are not used for relative yaw."""
    max_state_age_s: float = 0.3
    d_hat_mode: DHatMode = DHatMode.DESIRED
    """Where the NMPC's d_hat comes from (the NMPC's slot count is NmpcConfig.slots)."""
    d_hat_m: float = 2.0
    use_mutual_bearings: bool = True
    bring_bearings_to_now: bool = True
    """NMPC: correct each own bearing for the agent's own motion since it was measured."""
    bring_observed_bearings_to_now: bool = True
    """NMPC: the same for the in-neighbours' measurements of this agent (docs/math.md)."""
    mpc_observed_bearings: bool = True
    """NMPC: also steer the bearings in-neighbours measure of this agent, as the rigidity
    baseline does (docs/math.md); False flies the paper's cost, own bearings only."""
    mpc_observed_weight: float = 1.0
    """NMPC: weight of each observed slot relative to an own slot."""
    rigidity: RigidityConfig = field(default_factory=RigidityConfig)
    neighbour_plans: bool = False
    """NMPC collision avoidance: predict each neighbour with its published plan
    (on_neighbour_plan) where no velocity is measured, instead of (15)."""
    guard_others: bool = True
    """NMPC collision avoidance with DHatMode.SHAPE: also keep d_min from the agents that
    are neither neighbour nor observer (in free own slots, AgentCore._guarded_others)."""
    fov_search: FovSearch = FovSearch.OFF
    """NMPC with a camera: give the out-neighbours it does not see a slot at their predicted
    direction, for the field-of-view and separation constraints (AgentCore._unseen_slots,
    docs/math.md item 18); OFF: no slot (the first passes)."""
    unseen_memory_s: float = 1.0
    """FovSearch: how old this agent's last own bearing of an unseen neighbour may be to
    predict it from (at most OwnMotionHistory's 1 s span)."""
    search_yaw_rate_rad_s: float = 1.0
    """FovSearch: the yaw rate at which an agent that neither sees a neighbour nor is seen
    turns in place (a 120 deg camera sweeps the horizon in 6.3 s at 1 rad/s); 0: it holds."""
    shape_max_age_s: float | None = None
    """DHatMode.SHAPE: how old a bearing (own or published) may be to enter the shape
    estimate; None: max_measurement_age_s. Longer lets a camera's intermittent bearings
    fix the shape (docs/math.md item 18), at the price of stale directions."""


@dataclass(frozen=True)
class ControlStep:
    """One control step's output and what the status message reports (the controller
    contract, agent/command.py).

    A FLYING step carries the controller's command and its solver status; a HOLD step a
    hover, its hold reason, and no solver status (no solver ran)."""

    thrust_rates: ThrustRates
    """The vehicle command, whichever controller ran (not yet clamped: CommandGate)."""
    velocity_yaw_rate: VelocityYawRate | None
    """The rigidity baseline's setpoint that thrust_rates was converted from; else None."""
    mode: StepMode
    solver_status: SolverStatus | None = SolverStatus.OK
    solve_ms: float = 0.0
    iterations: int = 0
    cost: float = 0.0
    active_slots: int = 0
    predicted_positions_yaw: np.ndarray | None = field(default=None, repr=False)
    data_ages_s: dict[str, float] = field(default_factory=dict)
    hold_reason: HoldReason | None = None

    def __post_init__(self) -> None:
        holding = self.mode is StepMode.HOLD
        if (self.hold_reason is not None) != holding or (self.solver_status is None) != holding:
            raise ValueError(f"a {self.mode} step with hold reason {self.hold_reason} and "
                             f"solver status {self.solver_status}")

    @property
    def is_fallback(self) -> bool:
        """The command is not the controller's own answer: a solver fallback (shifted plan,
        hover, invalid input) or a hold for want of data or state (not a commanded hold).
        Every count of fallbacks (the agent process, `formation fly`, the Monte Carlo) is a
        count of these steps."""
        if self.hold_reason is not None:
            return self.hold_reason.is_fallback
        return self.solver_status is not None and self.solver_status.is_fallback

    @property
    def status_text(self) -> str:
        """AgentStatus.solver_status: the solver status, or the hold reason."""
        return str(self.hold_reason or self.solver_status)


@dataclass
class _Stamped(Generic[T]):
    value: T
    stamp_s: float


GUARD_SLOT_WEIGHT = 1e-6
"""The bearing weight of a slot that only carries a guarded non-neighbour's separation (its
field-of-view flag is 0: the camera constraint does not keep it in view)."""
UNSEEN_SLOT_WEIGHT = GUARD_SLOT_WEIGHT
"""The bearing weight of a slot that carries an unseen neighbour's predicted direction
(FovSearch): the bearing cost ignores it, the field-of-view and separation entries are in use."""
GUARD_RADIUS_M = 2.5
"""Non-neighbours farther than this (in the shape estimate) are not guarded."""

YAW_AGREEMENT_TILTS_DEG = (30.0, 60.0)
"""The yaw agreement is at full strength below the first tilt and off above the second: a
strongly tilted vehicle's yaw (and the yaw frame its bearings are in) is ill-defined, and
chasing a parent's yaw then flipped vehicles in a campaign (docs/math.md item 19)."""


_YAW_AGREEMENT_COS = tuple(math.cos(math.radians(a)) for a in YAW_AGREEMENT_TILTS_DEG)


def yaw_agreement_gain(quaternion: np.ndarray) -> float:
    """1 when level, falling linearly in cos(tilt) to 0 at YAW_AGREEMENT_TILTS_DEG[1]."""
    q = np.asarray(quaternion, float)
    level = float(cos_tilt(q)) / max(float(q @ q), 1e-12)
    full, off = _YAW_AGREEMENT_COS
    return min(max((level - off) / (full - off), 0.0), 1.0)


class AgentCore:
    """Agent `agent_id`'s decentralised controller with its data bookkeeping."""

    def __init__(self, agent_id: int, params: VehicleParams, config: AgentCoreConfig,
                 nmpc: BearingNmpc | None = None) -> None:
        if config.controller not in CONTROLLERS:
            raise ValueError(f"controller must be one of {CONTROLLERS}, got {config.controller!r}")
        if config.controller == "mpc" and nmpc is None:
            raise ValueError("the mpc controller needs a BearingNmpc instance")
        if config.d_hat_mode not in set(DHatMode):
            raise ValueError(f"d_hat_mode must be one of {[str(m) for m in DHatMode]}, "
                             f"got {config.d_hat_mode!r}")
        if config.fov_search not in set(FovSearch):
            raise ValueError(f"fov_search must be one of {[str(m) for m in FovSearch]}, "
                             f"got {config.fov_search!r}")
        if config.shape_max_age_s is not None and not (
                math.isfinite(config.shape_max_age_s) and config.shape_max_age_s > 0.0):
            raise ValueError(f"shape_max_age_s must be > 0 s, got {config.shape_max_age_s!r}")
        if not (math.isfinite(config.search_yaw_rate_rad_s)
                and abs(config.search_yaw_rate_rad_s) <= 3.0):
            raise ValueError(f"search_yaw_rate_rad_s must be within +-3 rad/s, "
                             f"got {config.search_yaw_rate_rad_s!r}")
        if not (0.0 <= config.unseen_memory_s <= 1.0):
            raise ValueError(f"unseen_memory_s must be in [0, 1] s, got {config.unseen_memory_s!r}")
        self.agent_id = agent_id
        self.params = params
        self.config = config
        self.nmpc = nmpc
        self.reference: FormationReference | None = None
        self.motion = TrivialMotion()
        self.formation_scale_m: float | None = None
        """s_F measured by the ground station (set_motion), for DHatMode.DESIRED."""
        self._state: _Stamped[VehicleState] | None = None
        self._own_yaw = 0.0
        """The state's yaw (8), computed once per state (own_yaw)."""
        self._own_rz: np.ndarray | None = None
        """rot_z(own_yaw()), computed once per state when first needed."""
        self._motion_history = OwnMotionHistory()
        self._own_bearings: dict[int, _Stamped[np.ndarray]] = {}
        self._neighbour_yaws: dict[int, _Stamped[float]] = {}
        self._measurements_of_others: dict[tuple[int, int], _Stamped[np.ndarray]] = {}
        self.relative_yaw_sources: dict[int, str] = {}
        self.departed: set[int] = set()
        """Agents whose process left (liveliness): their slots get weight 0 until they rejoin."""
        self._departed_at_s: dict[int, float] = {}
        self._ranges: dict[int, _Stamped[float]] = {}
        """Measured distances to other agents (DHatMode.MEASURED)."""
        self.detections = CameraDetections(config.max_measurement_age_s)
        """The camera's detections and the other cameras' ranges of this agent."""
        self._velocities: dict[int, _Stamped[np.ndarray]] = {}
        """Measured world velocities of other agents (the separation constraint's prediction)."""
        self._shape: dict[int, np.ndarray] | None = None
        """DHatMode.SHAPE: this step's reconstructed positions by id (None: not fixed)."""
        self._shape_stamp_s: float | None = None
        self._slot_assignment: dict[str, list[tuple[int, float]]] = {}
        """When the shape was last fixed (data_ages' "shape")."""
        self.plans = NeighbourPlans(nmpc.structure.interval_s if nmpc else 0.1)
        """Neighbours' published plans (on_neighbour_plan): the separation constraint's
        prediction where no velocity is measured."""

    # ---- inputs -------------------------------------------------------------------------
    def set_reference(self, reference: FormationReference) -> None:
        if self.reference is None or reference.version != self.reference.version:
            if self.nmpc is not None:
                self.nmpc.reset()
        self.reference = reference

    def set_motion(self, motion: TrivialMotion, formation_scale_m: float | None = None) -> None:
        """The commanded trivial motion and, when the ground station measures it, the
        formation's current scale s_F (m; None: unknown)."""
        self.motion = motion
        self.formation_scale_m = formation_scale_m

    def on_ranges(self, ranges: dict[int, float], stamp_s: float,
                  velocities_world: dict[int, np.ndarray] | None = None) -> None:
        """Measured distances (m) to other agents by id, for DHatMode.MEASURED, and their
        world velocities (m/s), for the NMPC's separation constraint; a non-finite or
        non-positive distance, a non-finite velocity is dropped."""
        for agent_id, distance in ranges.items():
            if math.isfinite(distance) and distance > 0:
                self._ranges[agent_id] = _Stamped(float(distance), stamp_s)
        for agent_id, velocity in (velocities_world or {}).items():
            velocity = np.asarray(velocity, float).reshape(3)
            if np.all(np.isfinite(velocity)):
                self._velocities[agent_id] = _Stamped(velocity, stamp_s)

    def on_neighbour_plan(self, agent_id: int, positions_yaw: np.ndarray, yaw_rad: float,
                          received_s: float) -> None:
        """A neighbour's published NMPC plan (agent/<id>/trajectory), received at received_s
        (agent/neighbour_plans.py); a malformed one is counted (plans.dropped) and dropped."""
        self.plans.add(agent_id, positions_yaw, yaw_rad, received_s)

    def on_state(self, state: VehicleState) -> None:
        self._state = _Stamped(state, state.stamp_s)
        self._own_yaw = float(yaw_from_quaternion(state.quaternion))
        self._own_rz = None
        self._motion_history.add(state.stamp_s, self._own_yaw, state.velocity_world_m_s)

    def on_own_bearings(self, targets: list[int], bearings: np.ndarray, stamp_s: float,
                        frame: str = "yaw") -> None:
        """Bearings this agent measures (sim, mocap or camera); body ones are re-projected (6)."""
        bearings = np.asarray(bearings, float).reshape(-1, 3)
        if frame == "body":
            if self._state is None:
                return
            bearings = body_to_yaw_frame(bearings, self._state.value.quaternion)
        for target, beta in zip(targets, bearings):
            self._own_bearings[int(target)] = _Stamped(beta, stamp_s)

    def on_detections(self, targets: list[int], bearings_body: np.ndarray,
                      distances_m: list[float], stamp_s: float) -> None:
        """Every vehicle this agent's camera sees (simulator.sensors.emulate_detections):
        body-frame bearings, re-projected (6), and ranges from their apparent size. A fresh
        one gives a slotted neighbour's d_hat and guards a vehicle in no slot."""
        if self._state is None:
            return
        directions = body_to_yaw_frame(np.asarray(bearings_body, float).reshape(-1, 3),
                                       self._state.value.quaternion)
        self.detections.add(targets, directions, distances_m, stamp_s)

    def on_neighbour_detections(self, observer: int,
                                seen: dict[int, tuple[np.ndarray, float, float]]) -> None:
        """Another camera's fresh detections (CameraDetections.fresh of its agent: target ->
        (direction in its yaw frame, range, stamp))."""
        self.detections.add_observer(observer, self.agent_id, seen)

    def on_neighbour_yaw(self, agent_id: int, yaw_rad: float, stamp_s: float) -> None:
        self._rejoin_if_newer(agent_id, stamp_s)
        self._neighbour_yaws[agent_id] = _Stamped(float(yaw_rad), stamp_s)

    def on_neighbour_bearings(self, observer: int, targets: list[int], bearings: np.ndarray,
                              stamps_s: list[float]) -> None:
        """Bearings another agent measured (yaw frame of the observer)."""
        self._rejoin_if_newer(observer, max(stamps_s, default=-math.inf))
        for target, beta, stamp in zip(targets, np.asarray(bearings, float).reshape(-1, 3),
                                       stamps_s):
            self._measurements_of_others[(observer, int(target))] = _Stamped(beta, stamp)

    def forget_agent(self, agent_id: int, now_s: float) -> None:
        """A neighbour left (liveliness): drop its data and zero the slots that observe it,
        until it rejoins (liveliness again, or data it made after now_s)."""
        self.departed.add(agent_id)
        self._departed_at_s[agent_id] = now_s
        self._neighbour_yaws.pop(agent_id, None)
        for key in [k for k in self._measurements_of_others if k[0] == agent_id]:
            del self._measurements_of_others[key]

    def rejoin_agent(self, agent_id: int) -> None:
        self.departed.discard(agent_id)
        self._departed_at_s.pop(agent_id, None)

    def _rejoin_if_newer(self, agent_id: int, stamp_s: float) -> None:
        """Data stamped after an agent's leave proves it is back, even when the liveliness
        announcement of its return was lost (Zenoh's best-effort links lose declarations)."""
        if agent_id in self.departed and stamp_s > self._departed_at_s.get(agent_id, math.inf):
            self.rejoin_agent(agent_id)

    # ---- derived quantities -------------------------------------------------------------
    @property
    def state(self) -> VehicleState | None:
        return None if self._state is None else self._state.value

    def own_yaw(self) -> float:
        return self._own_yaw if self._state else 0.0

    def _own_rot_z(self) -> np.ndarray:
        """Rz(own yaw), the same matrix for every use in one step (read-only)."""
        if self._own_rz is None:  # on_state clears it
            self._own_rz = rot_z(self.own_yaw())
            self._own_rz.setflags(write=False)
        return self._own_rz

    def _fresh(self, item: _Stamped[T] | None, now_s: float, max_age_s: float
               ) -> TypeGuard[_Stamped[T]]:
        return item is not None and now_s - item.stamp_s <= max_age_s

    def fresh_own_bearings(self, now_s: float) -> dict[int, np.ndarray]:
        wanted = self.reference.out_neighbours(self.agent_id) if self.reference else []
        return {j: self._own_bearings[j].value for j in wanted
                if j not in self.departed and self._fresh(self._own_bearings.get(j), now_s,
                               self.config.max_measurement_age_s)
                and all(map(math.isfinite, self._own_bearings[j].value))}

    def bearing_stamps(self, targets: list[int]) -> list[float]:
        """When each of these own bearings was measured (for republishing them)."""
        return [self._own_bearings[j].stamp_s for j in targets]

    def newest_bearing_stamp(self) -> float:
        return max((item.stamp_s for item in self._own_bearings.values()), default=0.0)

    def relative_yaw(self, other: int, now_s: float) -> float | None:
        """psi_other - psi_self: from mutual bearings if both are fresh, else exchanged yaws."""
        if self.config.use_mutual_bearings:
            mine = self._own_bearings.get(other)
            theirs = self._measurements_of_others.get((other, self.agent_id))
            max_age = self.config.max_measurement_age_s
            if self._fresh(mine, now_s, max_age) and self._fresh(theirs, now_s, max_age):
                estimate = relative_yaw_from_mutual_bearings(mine.value, theirs.value)
                if estimate is not None:
                    self.relative_yaw_sources[other] = "mutual_bearings"
                    return estimate
        yaw = self._neighbour_yaws.get(other)
        if self._fresh(yaw, now_s, self.config.max_yaw_age_s) and self._state is not None:
            self.relative_yaw_sources[other] = "exchanged_yaw"
            return float(wrap_angle(yaw.value - self.own_yaw()))
        self.relative_yaw_sources[other] = "none"
        return None

    def observed_bearings(self, now_s: float) -> list[ObservedBearing]:
        """The fresh measurements others make of this agent, with relative yaw (rigidity)."""
        observed: list[ObservedBearing] = []
        reference = self.reference
        if reference is None:
            return observed
        for observer in reference.in_neighbours(self.agent_id):
            if observer in self.departed:
                continue
            item = self._measurements_of_others.get((observer, self.agent_id))
            if item is None or not self._fresh(item, now_s, self.config.max_measurement_age_s):
                continue
            relative = self.relative_yaw(observer, now_s)
            if relative is None or not all(map(math.isfinite, item.value)):
                continue
            desired = reference.desired_bearings[(observer, self.agent_id)]
            observed.append(ObservedBearing(item.value, desired, relative, observer, item.stamp_s))
        return observed

    def desired_motion_yaw(self) -> tuple[np.ndarray, float, np.ndarray]:
        """(12) for this agent: its yaw-frame velocity, yaw rate, and v_F in its yaw frame."""
        if self.motion.is_still:
            return np.zeros(3), self.motion.yaw_rate_rad_s, np.zeros(3)
        v_formation_yaw = self._own_rot_z().T @ np.asarray(self.motion.velocity_world, float)
        return self.trivial_velocity_yaw(np.zeros(3)), self.motion.yaw_rate_rad_s, v_formation_yaw

    def trivial_velocity_yaw(self, relative_position_yaw: np.ndarray) -> np.ndarray:
        """(12) at a point `relative_position_yaw` from this agent (its yaw frame): this
        agent's own velocity at 0, a neighbour's there for the prediction (15). Zero for a
        still formation (the same zeros the algebra gives, without it)."""
        if self.motion.is_still:
            return np.zeros(3)
        rz = self._own_rot_z()
        if self.reference is None:
            return rz.T @ np.asarray(self.motion.velocity_world, float)
        offset_yaw = self.reference.offset_from_centroid_yaw(self.agent_id) + relative_position_yaw
        return rz.T @ agent_velocity_world(self.motion, rz @ offset_yaw,
                                           self.reference.desired_scale())

    def data_ages(self, now_s: float) -> dict[str, float]:
        ages = {"state": now_s - self._state.stamp_s if self._state else math.inf}
        for j, item in self._own_bearings.items():
            ages[f"bearing/{j}"] = now_s - item.stamp_s
        for j, yaw in self._neighbour_yaws.items():
            ages[f"yaw/{j}"] = now_s - yaw.stamp_s
        for j in self.departed:
            ages[f"departed/{j}"] = -1.0
        if self._shape_stamp_s is not None:
            ages["shape"] = now_s - self._shape_stamp_s
        if self.config.neighbour_plans:
            for j, received_s in self.plans.received_s().items():
                ages[f"plan/{j}"] = now_s - received_s
        return {k: (v if math.isfinite(v) else -1.0) for k, v in ages.items()}

    # ---- the control step ---------------------------------------------------------------
    def step(self, now_s: float) -> ControlStep:
        ages = self.data_ages(now_s)
        stamped_state = self._state
        if stamped_state is None or not self._fresh(stamped_state, now_s,
                                                    self.config.max_state_age_s):
            # A stale attitude must not steer: hover thrust and zero rates only.
            self._forget_plan()
            return ControlStep(level_hover_command(None, self.params), None, StepMode.HOLD,
                               solver_status=None, hold_reason=HoldReason.NO_STATE,
                               data_ages_s=ages)
        bearings = self.fresh_own_bearings(now_s)
        observed = self.observed_bearings(now_s) if self._uses_observed_bearings() else []
        reference = self.reference  # None: no bearing is wanted, so none is fresh
        if reference is None or (not bearings and not observed):
            self._forget_plan()
            return ControlStep(braking_hover_command(self.state, self.params,
                                                     self._search_yaw_rate(reference),
                                                     self._hold_clearance(now_s)), None,
                               StepMode.HOLD, solver_status=None,
                               hold_reason=HoldReason.NO_DATA, data_ages_s=ages)
        if self.config.controller == "rigidity":
            return self._rigidity_step(reference, stamped_state.value, bearings, observed, ages)
        return self._mpc_step(reference, stamped_state.value, bearings, observed, ages, now_s)

    def _hold_clearance(self, now_s: float) -> np.ndarray | None:
        """A hold's velocity away from the vehicles its camera (or a relay) places within
        2 d_min, with NMPC collision avoidance on (fallback.clearance_velocity; docs/math.md
        item 21 (d)); None: brake to rest (no avoidance, or nothing detected)."""
        if self.nmpc is None or not self.nmpc.config.collision_avoidance:
            return None
        detected = self._detected_others(now_s)
        if not detected:
            return None
        return clearance_velocity([(direction, distance)
                                   for distance, direction in detected.values()],
                                  2.0 * self.nmpc.config.min_distance_m)

    def _search_yaw_rate(self, reference: FormationReference | None) -> float:
        """The yaw rate of a hold for want of data: search_yaw_rate_rad_s when the agent
        searches with a camera (FovSearch, the field-of-view constraint on) and has
        neighbours to find, else 0 (docs/math.md item 18)."""
        searching = (self.config.fov_search != FovSearch.OFF and self.nmpc is not None
                     and self.nmpc.config.fov_constraint and reference is not None
                     and bool(reference.out_neighbours(self.agent_id)))
        return self.config.search_yaw_rate_rad_s if searching else 0.0

    def _forget_plan(self) -> None:
        """A hold makes the NMPC's plan stale (its warm start is shifted by one period per
        solve, not by the hold's length): the next solve is a cold start; no slot is in use."""
        self._slot_assignment = {}
        if self.nmpc is not None:
            self.nmpc.reset()

    def _uses_observed_bearings(self) -> bool:
        return self.config.controller == "rigidity" or self.config.mpc_observed_bearings

    def _rigidity_step(self, reference: FormationReference, state: VehicleState,
                       bearings: dict[int, np.ndarray], observed: list[ObservedBearing],
                       ages: dict[str, float]) -> ControlStep:
        velocity_yaw, yaw_rate, _ = self.desired_motion_yaw()
        targets = sorted(bearings)
        command = rigidity_command(
            [bearings[j] for j in targets],
            [reference.desired_bearings[(self.agent_id, j)] for j in targets],
            observed, self.config.rigidity, velocity_yaw, yaw_rate)
        thrust_rates = velocity_to_thrust_rates(command, state, self.params)
        return ControlStep(thrust_rates, command, StepMode.FLYING,
                           active_slots=len(targets) + len(observed), data_ages_s=ages)

    def _d_hat(self, reference: FormationReference, target: int) -> float:
        if self.config.d_hat_mode == DHatMode.MEASURED:
            measured = self._ranges.get(target)
            if measured is not None and self._state is not None and self._fresh(
                    measured, self._state.stamp_s, self.config.max_measurement_age_s):
                return measured.value
        if self.config.d_hat_mode not in (DHatMode.ONE, DHatMode.CONSTANT) \
                and self._state is not None:
            camera = self.detections.range_of(target, self._state.stamp_s)
            if camera is not None:  # a range a camera measures now beats an estimate
                return camera
        if self.config.d_hat_mode == DHatMode.SHAPE and self._shape is not None:
            return float(np.linalg.norm(self._shape[target] - self._shape[self.agent_id]))
        if self.config.d_hat_mode in (DHatMode.DESIRED, DHatMode.MEASURED, DHatMode.SHAPE):
            distance = reference.desired_distance(self.agent_id, target)
            if self.formation_scale_m is None:
                return distance
            return distance * self.formation_scale_m / reference.desired_scale()
        if self.config.d_hat_mode == DHatMode.ONE:
            return 1.0
        return self.config.d_hat_m

    @property
    def slot_assignment(self) -> dict[str, list[tuple[int, float]]]:
        """The last NMPC step's slots as (agent id, d_hat m) per kind: "own" (measured
        neighbours), "guarded" (non-neighbours, separation only), "unseen" (FovSearch) and
        "observed" (in-neighbours); {} before the first NMPC step. For campaigns' traces."""
        return self._slot_assignment

    @property
    def shape_estimate(self) -> dict[int, np.ndarray] | None:
        """DHatMode.SHAPE's positions of the last step (None: not fixed, or another mode)."""
        return self._shape

    def _estimate_shape(self, reference: FormationReference, now_s: float
                        ) -> dict[int, np.ndarray] | None:
        """DHatMode.SHAPE's positions from the fresh bearings and yaws (None otherwise)."""
        if self.config.d_hat_mode != DHatMode.SHAPE:
            return None
        age = (self.config.max_measurement_age_s if self.config.shape_max_age_s is None
               else self.config.shape_max_age_s)
        own = {j: b.value for j, b in self._own_bearings.items() if self._fresh(b, now_s, age)}
        if self.config.shape_max_age_s is not None and len(self._motion_history):
            # An older own bearing is in the yaw frame of its time: turn it into today's (a
            # published one is turned by the observer's latest yaw, which may have moved).
            own = {j: rot_z(self._motion_history.yaw_at(self._own_bearings[j].stamp_s)
                            - self.own_yaw()) @ beta for j, beta in own.items()}
        others = {key: b.value for key, b in self._measurements_of_others.items()
                  if self._fresh(b, now_s, age)}
        yaws = {k: y.value for k, y in self._neighbour_yaws.items()
                if self._fresh(y, now_s, self.config.max_yaw_age_s)}
        scale = (self.formation_scale_m if self.formation_scale_m is not None
                 else reference.desired_scale())
        return shape_positions(reference, self.agent_id, self.own_yaw(), own, others, yaws,
                               scale)

    def _guarded_others(self, nmpc: BearingNmpc, targets: list[int],
                        observed: list[ObservedBearing]
                        ) -> list[tuple[int, np.ndarray, float]]:
        """(id, direction in the yaw frame, distance) of the agents that are no neighbour
        and no observer in a slot, nearest first, within GUARD_RADIUS_M, for the free own
        slots: those the camera detects now (on_detections), and with DHatMode.SHAPE those the
        shape places; collision avoidance guards them (each in a free own slot at a
        vanishing bearing weight, its desired bearing its current one, and no field-of-view
        entry: NmpcInputs.fov_slots 0)."""
        config = nmpc.config
        if not config.collision_avoidance or not self.config.guard_others:
            return []
        slotted = set(targets) | {o.observer_id for o in observed[: config.observed_slots]}
        found: dict[int, tuple[float, np.ndarray]] = {}
        if self._shape is not None:
            own = self._shape[self.agent_id]
            turn = rot_z(self.own_yaw()).T
            for j, position in self._shape.items():
                distance = float(np.linalg.norm(position - own))
                if j != self.agent_id and distance > 0.0:
                    found[j] = (distance, turn @ (position - own) / distance)
        now_s = self._state.stamp_s if self._state is not None else -math.inf
        found.update(self._detected_others(now_s))  # measured now: before the shape's estimate
        others = sorted((distance, j, direction) for j, (distance, direction) in found.items()
                        if j not in slotted and j not in self.departed
                        and distance <= GUARD_RADIUS_M)
        free = config.slots - len(targets)
        return [(j, direction, distance) for distance, j, direction in others[:free]]

    def _detected_others(self, now_s: float) -> dict[int, tuple[float, np.ndarray]]:
        """Id -> (distance to guard, unit direction in the yaw frame) of every vehicle this
        agent's camera detects now, or another camera places relative to it (the relay, at
        its lower bound: guard_distance); the own camera's detection wins. Departed agents
        are left out."""
        found: dict[int, tuple[float, np.ndarray]] = {}
        if self.detections.relayed:  # what another camera sees of this agent and of j
            turns = {k: t for k in self.detections.relayed
                     if (t := self.relative_yaw(k, now_s)) is not None}
            for j, (offset, sigma) in self.detections.relayed_offsets(self.agent_id, turns,
                                                                      now_s).items():
                distance = float(np.linalg.norm(offset))
                if distance > 0.0:
                    found[j] = (guard_distance(distance, sigma), offset / distance)
        for j, (direction, distance, _) in self.detections.fresh(now_s).items():
            found[j] = (distance, direction)
        return {j: entry for j, entry in found.items() if j not in self.departed}

    def _unseen_slots(self, reference: FormationReference, targets: list[int],
                      observed: list[ObservedBearing], free: int, now_s: float
                      ) -> list[tuple[int, np.ndarray]]:
        """(id, predicted direction in the yaw frame) of the out-neighbours without a fresh own
        bearing, for up to `free` own slots (FovSearch; docs/math.md item 18): the neighbour's
        fresh measurement of this agent turned by the relative yaw, else the shape's direction,
        else this agent's last bearing of it brought to now (up to unseen_memory_s old), else
        (FovSearch.DESIRED) the desired bearing. None known: no slot."""
        mode = self.config.fov_search
        if mode == FovSearch.OFF or free <= 0:
            return []
        seen_by = {o.observer_id: o for o in observed}
        turn = self._own_rot_z().T
        out: list[tuple[int, np.ndarray]] = []
        for j in reference.out_neighbours(self.agent_id):
            if j in targets or j in self.departed or len(out) >= free:
                continue
            direction: np.ndarray | None = None
            if j in seen_by:
                direction = -self._observed_direction_now(
                    seen_by[j], self._d_hat(reference, j), now_s)
            elif self._shape is not None and j in self._shape:
                delta = self._shape[j] - self._shape[self.agent_id]
                if float(np.linalg.norm(delta)) > 1e-6:
                    direction = turn @ delta
            if direction is None:
                last = self._own_bearings.get(j)
                if last is not None and self._fresh(last, now_s, self.config.unseen_memory_s) \
                        and np.all(np.isfinite(last.value)):
                    direction = bearing_brought_to_now(
                        last.value, last.stamp_s, now_s, self._d_hat(reference, j),
                        np.asarray(self.motion.velocity_world, float), self._motion_history,
                        self.config.unseen_memory_s)
            if direction is None and mode == FovSearch.DESIRED:
                direction = np.asarray(reference.desired_bearings[(self.agent_id, j)], float)
            if direction is None:
                continue
            norm = float(np.linalg.norm(direction))
            if np.isfinite(norm) and norm > 1e-9:
                out.append((j, direction / norm))
        return out

    def _bearing_now(self, target: int, bearing: np.ndarray, d_hat_m: float,
                     now_s: float) -> np.ndarray:
        if not self.config.bring_bearings_to_now:
            return bearing
        return bearing_brought_to_now(
            bearing, self._own_bearings[target].stamp_s, now_s, d_hat_m,
            np.asarray(self.motion.velocity_world, float), self._motion_history,
            self.config.max_measurement_age_s)

    def _observed_direction_now(self, seen: ObservedBearing, d_hat_m: float,
                                now_s: float) -> np.ndarray:
        """Rz(psi_k - psi_i) beta_ki: from observer k to this agent, this agent's yaw frame."""
        if not self.config.bring_observed_bearings_to_now or seen.measured_s is None:
            return rot_z(seen.relative_yaw_rad) @ seen.bearing_k_yaw
        return observed_bearing_brought_to_now(
            seen.bearing_k_yaw, seen.relative_yaw_rad, seen.measured_s, now_s, d_hat_m,
            np.asarray(self.motion.velocity_world, float), self._motion_history,
            self.config.max_measurement_age_s)

    def _yaw_agreement(self, reference: FormationReference, now_s: float) -> float | None:
        """The yaw change that gives this agent its desired yaw relative to its yaw-tree
        parent (formation/yaw_tree.py), or None (the root, a departed parent, no data)."""
        parent = reference.yaw_parent(self.agent_id)
        if parent is None or parent in self.departed:
            return None
        relative = self.relative_yaw(parent, now_s)
        if relative is None:
            return None
        return float(wrap_angle(relative - reference.desired_relative_yaw(self.agent_id, parent)))

    def _observed_slots(self, nmpc: BearingNmpc, reference: FormationReference,
                        observed: list[ObservedBearing], now_s: float) -> ObservedSlots | None:
        """In-neighbours' measurements of this agent, turned into its yaw frame and brought to
        now like its own bearings."""
        from agent.nmpc import ObservedSlots

        count = min(len(observed), nmpc.config.observed_slots)
        if count == 0:
            return None
        chosen = observed[:count]
        d_hat = np.array([self._d_hat(reference, o.observer_id) for o in chosen])
        directions = np.array([self._observed_direction_now(o, d, now_s)
                               for o, d in zip(chosen, d_hat)])
        return ObservedSlots(
            directions_yaw=directions,
            desired_yaw=np.array([rot_z(o.relative_yaw_rad) @ o.desired_k_yaw for o in chosen]),
            weights=np.full(count, self.config.mpc_observed_weight), d_hat_m=d_hat,
            velocities_yaw=np.zeros((count, 3)) if self.motion.is_still else
            np.array([self.trivial_velocity_yaw(-o * d) for o, d in zip(directions, d_hat)]))

    def _separation_velocities(self, nmpc: BearingNmpc, targets: list[int],
                               neighbour_velocities: np.ndarray, observed: list[ObservedBearing],
                               observed_slots: ObservedSlots | None, now_s: float
                               ) -> np.ndarray | None:
        """Own then observed slots' measured velocities in the yaw frame (on_ranges), else
        their published plans' (on_neighbour_plan), else the (15) velocity; None when
        neither is there."""
        if not (self._velocities or (self.plans and self.config.neighbour_plans)) \
                or not nmpc.config.collision_avoidance:
            return None
        m = nmpc.config.observed_slots
        observers = [o.observer_id for o in observed[: m]]
        velocities = np.zeros((nmpc.config.slots + m, 3))
        velocities[: len(targets)] = neighbour_velocities[: len(targets)]
        if observed_slots is not None and observed_slots.velocities_yaw is not None:
            given = observed_slots.velocities_yaw
            velocities[nmpc.config.slots: nmpc.config.slots + len(given)] = given
        turn = rot_z(self.own_yaw()).T
        for index, agent_id in [*enumerate(targets),
                                *((nmpc.config.slots + k, o) for k, o in enumerate(observers))]:
            measured = self._velocities.get(agent_id)
            planned = (self.plans.velocity_world(agent_id, now_s)
                       if self.config.neighbour_plans else None)
            if self._fresh(measured, now_s, self.config.max_measurement_age_s):
                velocities[index] = turn @ measured.value
            elif planned is not None:
                velocities[index] = turn @ planned
        return velocities

    def _mpc_step(self, reference: FormationReference, state: VehicleState,
                  bearings: dict[int, np.ndarray], observed: list[ObservedBearing],
                  ages: dict[str, float], now_s: float) -> ControlStep:
        from agent.nmpc import NmpcInputs

        nmpc = self.nmpc
        if nmpc is None:
            raise RuntimeError("the mpc controller has no BearingNmpc")  # __init__ refuses
        slots = nmpc.config.slots
        self._shape = self._estimate_shape(reference, now_s)
        if self._shape is not None:
            self._shape_stamp_s = now_s
        targets = sorted(bearings)[:slots]
        measured = np.tile([1.0, 0.0, 0.0], (slots, 1))
        desired = np.tile([1.0, 0.0, 0.0], (slots, 1))
        weights = np.zeros(slots)
        fov_slots = np.ones(slots)
        d_hat = np.full(slots, self.config.d_hat_m)
        for k, j in enumerate(targets):
            d_hat[k] = self._d_hat(reference, j)
            measured[k] = self._bearing_now(j, bearings[j], d_hat[k], now_s)
            desired[k] = reference.desired_bearings[(self.agent_id, j)]
            weights[k] = 1.0
        guarded = self._guarded_others(nmpc, targets, observed)
        for k, (_, direction, distance) in enumerate(guarded, start=len(targets)):
            measured[k] = desired[k] = direction
            d_hat[k], weights[k], fov_slots[k] = distance, GUARD_SLOT_WEIGHT, 0.0
        unseen = self._unseen_slots(reference, targets, observed,
                                    slots - len(targets) - len(guarded), now_s)
        for k, (j, direction) in enumerate(unseen, start=len(targets) + len(guarded)):
            measured[k], desired[k] = direction, reference.desired_bearings[(self.agent_id, j)]
            d_hat[k], weights[k] = self._d_hat(reference, j), UNSEEN_SLOT_WEIGHT
        velocity_yaw, yaw_rate, v_formation_yaw = self.desired_motion_yaw()
        neighbour_velocities = np.zeros((slots, 3)) if self.motion.is_still else \
            np.array([self.trivial_velocity_yaw(b * d) for b, d in zip(measured, d_hat)])
        observed_slots = self._observed_slots(nmpc, reference, observed, now_s)
        self._slot_assignment = {
            "own": [(j, float(d_hat[k])) for k, j in enumerate(targets)],
            "guarded": [(j, float(d)) for j, _, d in guarded],
            "unseen": [(j, float(d_hat[k])) for k, (j, _) in
                       enumerate(unseen, start=len(targets) + len(guarded))],
            "observed": [] if observed_slots is None else [
                (o.observer_id, float(d)) for o, d in zip(observed, observed_slots.d_hat_m)]}
        result = nmpc.solve(NmpcInputs(
            quaternion_world=np.asarray(state.quaternion, float),
            velocity_world=np.asarray(state.velocity_world_m_s, float),
            bearings_yaw=measured, desired_bearings_yaw=desired, slot_weights=weights,
            d_hat_m=d_hat, velocity_desired_yaw=velocity_yaw,
            yaw_rate_desired_rad_s=yaw_rate, formation_velocity_yaw=v_formation_yaw,
            neighbour_velocities_yaw=neighbour_velocities, observed=observed_slots,
            yaw_agreement_rad=self._yaw_agreement(reference, now_s),
            yaw_agreement_gain=yaw_agreement_gain(state.quaternion), fov_slots=fov_slots,
            separation_velocities_yaw=self._separation_velocities(
                nmpc, targets + [j for j, _, _ in guarded] + [j for j, _ in unseen],
                neighbour_velocities, observed,
                observed_slots, state.stamp_s)))
        return ControlStep(
            result.command, None, StepMode.FLYING,
            solver_status=result.status, solve_ms=result.solve_ms,
            iterations=result.iterations, cost=result.cost,
            active_slots=len(targets) + min(len(observed), nmpc.config.observed_slots),
            predicted_positions_yaw=result.predicted_positions_yaw, data_ages_s=ages)

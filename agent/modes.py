"""The agent's modes, hold reasons and solver statuses: one enum each.

They are StrEnums, so they go on the wire as the strings they always were (AgentStatus.mode,
AgentStatus.solver_status; docs/protocol.md).
"""

from __future__ import annotations

from enum import StrEnum


class AgentMode(StrEnum):
    """The agent process's mode, set by the ground station's commands (docs/runtime.md).

    Every value is one of the protocol's AgentStatus modes."""

    HOVER = "hover"
    """Taken off (or just started): hold position until 'start'."""
    FLYING = "flying"
    """Fly the formation controller."""
    HOLD = "hold"
    """Commanded hold: brake to rest."""
    EMERGENCY = "emergency"
    """Emergency stop: latched until 'land'."""
    LANDING = "landing"
    """The vehicle lands; no more commands are sent."""


class StepMode(StrEnum):
    """What one control step flew."""

    FLYING = "flying"
    """The controller's command (which may be the solver's own fallback, see SolverStatus)."""
    HOLD = "hold"
    """A braking (or, without a state, level) hover; the step's HoldReason says why."""


class HoldReason(StrEnum):
    """Why a control step holds instead of flying the controller."""

    NO_STATE = "no_state"
    """The vehicle's state is stale: level hover."""
    NO_DATA = "no_data"
    """No fresh bearing (nor, for the rigidity controller, observation) is left."""
    NO_FORMATION = "no_formation"
    """Told to fly, but no formation has arrived."""
    GS_TIMEOUT = "gs_timeout"
    """Told to fly, but the ground station's heartbeat stopped."""
    NOT_OFFBOARD = "not_offboard"
    """The vehicle left offboard (a watchdog trip, a pilot, a failsafe): brake, keeping the
    setpoint stream PX4 needs to re-enter offboard (agent/process.py)."""
    HOVER = "hover"
    HOLD = "hold"
    EMERGENCY = "emergency"
    LANDING = "landing"
    """The agent's mode (AgentMode) is not FLYING."""

    @property
    def is_fallback(self) -> bool:
        """The controller could not run on the data it had (rather than was told not to)."""
        return self in (HoldReason.NO_STATE, HoldReason.NO_DATA)


class SolverStatus(StrEnum):
    """How the controller produced its command (agent/nmpc.py; the rigidity law is always OK)."""

    OK = "ok"
    FALLBACK_SHIFTED = "fallback_shifted"
    """The previous plan, shifted by one control period (solver failure or late solve)."""
    FALLBACK_HOVER = "fallback_hover"
    """No usable plan left: the hover input."""
    INVALID_INPUT = "invalid_input"
    """The inputs were non-finite or degenerate: a fallback as above."""

    @property
    def is_fallback(self) -> bool:
        """The command is not a fresh solution."""
        return self is not SolverStatus.OK


class DHatMode(StrEnum):
    """Where the NMPC's neighbour distance d_hat of (15) comes from (AgentCoreConfig)."""

    CONSTANT = "constant"
    """AgentCoreConfig.d_hat_m for every neighbour (2.0 m, as in the paper's experiments)."""
    DESIRED = "desired"
    """The edge's desired distance at the formation's current scale: the desired formation's
    distance times s_F / s_d, with s_F the scale the ground station measures (MotionRef
    scale_m); the desired distance itself when no scale is known (lock-step campaigns, no
    mocap). One of the paper's options ("the desired distance corresponding to a desired
    formation scale"); the shipped default (docs/math.md item 16)."""
    ONE = "one"
    """1.0 for every neighbour."""
    MEASURED = "measured"
    """The neighbour's measured range ("an estimated distance", another of the paper's
    options), given by AgentCore.on_ranges (lock-step: FlightSetup.ranging, the true
    distance as a ranging sensor or the mocap would give it; nothing sends ranges to the
    real-time agents yet); DESIRED's value for a neighbour without a fresh range."""
    SHAPE = "shape"
    """The neighbour's distance in the formation's current shape, reconstructed from every
    fresh bearing the agent holds (its own, the others' published ones with their yaws) at
    the measured scale s_F (agent/shape_estimate.py, docs/math.md item 17 (d)); DESIRED's
    value when the bearings do not fix the shape."""


class FovSearch(StrEnum):
    """What the NMPC does about an out-neighbour its camera does not see (AgentCoreConfig;
    docs/math.md item 18)."""

    OFF = "off"
    """Nothing: an unseen neighbour has no slot (the first passes' behaviour)."""
    PREDICTED = "predicted"
    """The neighbour gets an own slot at a vanishing bearing weight whose bearing is its
    predicted direction: from its own fresh measurement of this agent turned by the
    relative yaw (a mutual edge), else from the shape estimate, else from this agent's last
    bearing of it (up to AgentCoreConfig.unseen_memory_s old) brought to now. The bearing
    cost ignores the slot; the field-of-view constraint turns the camera toward it and the
    separation constraint guards it. No direction known: no slot."""
    DESIRED = "desired"
    """PREDICTED, and where no direction is known the desired bearing (where the neighbour
    is at the desired formation): a search toward where it should be."""

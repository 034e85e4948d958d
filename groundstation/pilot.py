"""The pilot's side of the ground station: input, sequence, arena autopilot -> M_d and commands.

`FlightDirector.tick(now)` runs once per ground-station loop tick (50 Hz), before M_d is
published. In order:
1. read the pilot input (joystick, keyboard, script or none);
2. an emergency stop goes out first, at once (never rate-limited), and latches M_d at zero
   until 'land';
3. the other button events: takeoff / start / hold / land become commands,
   next / previous formation move through the sequence or formation list;
4. 'start' is sent once `start_when_alive` agents are alive and ready (SwarmView.ready_agents:
   hovering in offboard with their own bearings; sequence times count from the
   'start' the ground station sends, whoever triggered it);
5. the sequence's timed switches (a switch publishes the formation with a new version);
6. M_d = pilot + the sequence's steering leg, then the arena autopilot (20 Hz, per axis).
   Its hold is armed once the formation is inside the safety margin by the arena's standoff
   (hysteresis: ArenaAutopilot.ready_to_arm); leaving the margin
   then sends 'hold' once and zeroes M_d until the next 'start' (which brings the
   formation back in before re-arming).
"""

from __future__ import annotations

import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from formation.spec import FormationSpec
from formation.trivial import TrivialMotion
from groundstation.autopilot import ArenaAutopilot, ArenaConfig
from groundstation.input_mapping import EMERGENCY_STOP, InputSample
from groundstation.process import MOCAP_FRESH_S, GroundStation
from groundstation.sequence import FormationSequence

LOG = logging.getLogger("groundstation")
MODE_COMMANDS = ("takeoff", "start", "hold", "land")


@dataclass
class PilotInput:
    """A pilot input source: `read(t)` with t the time (s) since the ground station started."""

    kind: str
    """joystick, keyboard, script or none."""
    read: Callable[[float], InputSample]
    close: Callable[[], None] = lambda: None
    reports_connection: bool = False
    """True when `connected` means a device (joystick) is present."""


def no_input() -> PilotInput:
    return PilotInput("none", lambda _t: InputSample())


def add_motions(a: TrivialMotion, b: TrivialMotion) -> TrivialMotion:
    v = np.add(a.velocity_world, b.velocity_world)
    return TrivialMotion((float(v[0]), float(v[1]), float(v[2])),
                         a.yaw_rate_rad_s + b.yaw_rate_rad_s, a.scale_rate_m_s + b.scale_rate_m_s)


@dataclass
class DirectorState:
    """What the monitor shows of the pilot side."""

    index: int = 0
    started_at: float | None = None
    """Wall time 'start' was sent (sequence t = 0)."""
    estopped: bool = False
    landing: bool = False
    arena_hold: bool = False
    arena_armed: bool = False
    """The formation has been inside the arena's safety margin by its standoff
    (ArenaAutopilot.ready_to_arm); leaving the margin now holds."""
    connected: bool = True
    pilot_motion: TrivialMotion = field(default_factory=TrivialMotion)
    last_event: str | None = None
    switches: list[tuple[float, int]] = field(default_factory=list)
    """(wall time, formation index) of every switch."""
    note: str = ""


class FlightDirector:
    def __init__(self, station: GroundStation, formations: list[FormationSpec],
                 pilot: PilotInput | None = None, *, sequence: FormationSequence | None = None,
                 arena: ArenaConfig | None = None, start_when_alive: int = 0,
                 launched_at: float | None = None) -> None:
        if not formations:
            raise ValueError("at least one formation")
        self.station = station
        self.formations = formations
        self.pilot = pilot or no_input()
        self.sequence = sequence
        self.autopilot = ArenaAutopilot(arena) if arena is not None else None
        self.start_when_alive = start_when_alive
        self.launched_at = time.time() if launched_at is None else launched_at
        self.state = DirectorState()
        self._auto_started = False
        self._presses: list[float] = []
        self._offset = 0
        self._scheduled = 0
        self._autopilot_next = 0.0
        self._autopilot_motion = TrivialMotion()

    # ---- queries ------------------------------------------------------------------------
    @property
    def formation(self) -> FormationSpec:
        return self.formations[self.state.index]

    def sequence_time(self, now: float) -> float | None:
        started = self.state.started_at
        return None if started is None else now - started

    # ---- the tick -----------------------------------------------------------------------
    def tick(self, now: float) -> None:
        sample = self.pilot.read(now - self.launched_at)
        events = sample.events
        if EMERGENCY_STOP in events:
            self.emergency_stop()
        for event in events:
            if event != EMERGENCY_STOP:
                self.handle(event, now)
        s = self.state
        s.connected = sample.connected
        s.pilot_motion = sample.motion
        if self.start_when_alive and not self._auto_started \
                and len(self.station.view.ready_agents()) >= self.start_when_alive:
            self._auto_started = True
            if not s.estopped:
                self.handle("start", now)
        self._follow_schedule(now)
        self.station.motion = self._motion(now, sample)

    def emergency_stop(self) -> None:
        """Send the emergency stop now (first), latch M_d at zero until 'land'."""
        self.station.command(EMERGENCY_STOP)
        self.station.motion = TrivialMotion()
        s = self.state
        s.estopped, s.last_event, s.note = True, EMERGENCY_STOP, "EMERGENCY STOP"
        LOG.warning("emergency stop sent")

    def handle(self, event: str, now: float) -> None:
        s = self.state
        s.last_event = event
        if event == EMERGENCY_STOP:
            self.emergency_stop()
        elif event in MODE_COMMANDS:
            if s.estopped and event != "land":
                s.note = f"{event!r} ignored: emergency stop latched (land first)"
                return
            self.station.command(event)
            if event == "land":
                s.estopped, s.landing, s.note = False, True, "landing"
            elif event == "start":
                if s.arena_hold:   # resume: bring the formation back in, then re-arm
                    s.arena_armed = False
                s.landing, s.arena_hold, s.note = False, False, ""
                if s.started_at is None:
                    s.started_at = now
        elif event == "next_formation":
            self._step_formation(+1, now)
        elif event == "previous_formation":
            self._step_formation(-1, now)

    # ---- formations ---------------------------------------------------------------------
    def _scheduled_index(self, now: float) -> int:
        t = self.sequence_time(now)
        if self.sequence is None or t is None:
            return 0
        return self.sequence.active_index(t, self._presses)

    def _step_formation(self, step: int, now: float) -> None:
        t = self.sequence_time(now)
        if step > 0 and self.sequence is not None and t is not None:
            before = self._scheduled_index(now)
            self._presses.append(t)
            if self._scheduled_index(now) != before:
                self._apply_index(now)
                return
        self._offset += step
        self._apply_index(now)

    def _follow_schedule(self, now: float) -> None:
        scheduled = self._scheduled_index(now)
        if scheduled != self._scheduled:
            self._offset = 0   # timed starts are absolute: a scheduled switch wins
        self._apply_index(now)

    def _apply_index(self, now: float) -> None:
        scheduled = self._scheduled = self._scheduled_index(now)
        index = int(np.clip(scheduled + self._offset, 0, len(self.formations) - 1))
        self._offset = index - scheduled
        if index != self.state.index:
            self.state.index = index
            self.state.switches.append((now, index))
            self.station.set_formation(self.formations[index])
            LOG.info("formation %d/%d: %s", index + 1, len(self.formations),
                     self.formations[index].name)

    # ---- M_d ----------------------------------------------------------------------------
    def _motion(self, now: float, sample: InputSample) -> TrivialMotion:
        s = self.state
        if s.estopped or s.landing or s.arena_hold:
            return TrivialMotion()
        motion = sample.motion
        t = self.sequence_time(now)
        if self.sequence is not None and t is not None:
            motion = add_motions(motion, self.sequence.motion_at(t))
        if self.autopilot is None or t is None:
            return motion
        if now >= self._autopilot_next:
            self._autopilot_next = now + 1.0 / self.autopilot.config.rate_hz
            self._autopilot_motion = self._run_autopilot(now, motion)
        return TrivialMotion() if s.arena_hold else self._autopilot_motion

    def _run_autopilot(self, now: float, pilot: TrivialMotion) -> TrivialMotion:
        assert self.autopilot is not None
        frame = self.station.view.mocap
        ids = self.formation.ids
        if frame is None or now - frame.stamp_s > MOCAP_FRESH_S or not set(ids) <= set(frame.ids):
            self.state.note = "arena: no fresh mocap, M_d zero"
            return TrivialMotion()
        rows = [list(frame.ids).index(i) for i in ids]
        positions = np.asarray(frame.positions)[rows]
        if not self.state.arena_armed and self.autopilot.ready_to_arm(positions):
            self.state.arena_armed = True
            LOG.info("arena: the formation is inside the safety margin by the standoff, "
                     "hold armed")
        motion, hold = self.autopilot.update(positions, pilot,
                                             check_margin=self.state.arena_armed)
        if not self.state.arena_armed:
            self.state.note = "arena: bringing the formation inside the safety margin"
            return motion
        if hold:
            self.state.arena_hold = True
            self.state.note = "ARENA HOLD: left the safety margin (press start to resume)"
            self.station.command("hold")
            LOG.warning("arena: an agent left the safety margin, hold sent")
            return TrivialMotion()
        if self.state.note.startswith("arena:"):
            self.state.note = ""
        return motion

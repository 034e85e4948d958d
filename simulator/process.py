"""The `formation sim` process: vehicles in real time, emulated bearings, mocap truth.

Publishes one sensor frame per vehicle, sim/<id>/bearings (SimBearings, default 50 Hz, the
agents' control rate: each sample releases a control step): its emulated bearings ((7) or
camera frame, noise, dropout, field of view) and its onboard state (with the optional
yaw-estimate bias), so the step a frame releases has both fresh. The vehicles' frames are
spread over the period (vehicle k at k / n of it, to the physics tick), so the agents' steps
do not all start at once on a shared machine: each frame is sensed and stamped when it is
sent. And
sim/mocap (30 Hz truth, for the ground station only). Takes sim/<id>/command (thrust and
body rates) for the direct `zenoh` backend. A vehicle whose commands stop for
command_timeout_s holds level and descends slowly, as PX4 would; a fresh command resumes it.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from formation.quaternion import yaw_from_quaternion
from formation.spec import FormationSpec
from formation.types import ThrustRates
from formation.vehicle import VehicleParams
from protocol import keys
from protocol import messages as m
from simulator.mavlink_endpoint import EndpointConfig, MavlinkEndpoint
from simulator.px4_modes import RateSetpoint
from simulator.sensors import (
    DETECTION_RANGE_NOISE,
    by_observer,
    emulate_bearings,
    emulate_detections,
)
from simulator.setpoint_match import CommandRecord, Match, Setpoint, SetpointMatcher
from simulator.stats import SimStats, percentile
from simulator.world import SimulatedSwarm
from simulator.yaw_bias import apply_yaw_bias
from transport.bus import Bus
from transport.realtime import RealTimeLoop

LOG = logging.getLogger("simulator")
STATS_EVERY_S = 1.0
"""SimProcess.run(stats_path=...): how often the stats file is rewritten (loop time)."""
FRAME_DUE_TOLERANCE_S = 1e-9
"""A frame due within this of the physics time is due now (float sums of the period)."""


@dataclass(frozen=True)
class SimOptions:
    speed: float = 1.0
    tick_s: float = 0.005
    bearing_hz: float = 50.0
    """The sensor frames' rate (SimBearings: bearings and onboard state, per vehicle)."""
    mocap_hz: float = 30.0
    bearing_frame: str = "yaw"
    bearing_noise: float | None = None
    """None: the vehicle's noise_bearing."""
    dropout: float = 0.0
    fov_deg: float | None = None
    camera_detections: bool = False
    """With fov_deg: each frame also carries every vehicle the camera sees, with a range
    from its apparent size (SimBearings.detected*, simulator.sensors.emulate_detections)."""
    yaw_bias_deg: tuple[float, ...] = ()
    command_timeout_s: float = 0.5
    max_catch_up_s: float = 0.05
    """Most simulated time one tick catches up; a longer lag is dropped (slipped_s)."""
    noise: bool = True
    seed: int = 0
    physics_dt_s: float = 5e-3
    """RK4 step (s): 5 ms, the authors' model and the Monte Carlo's, one step per 200 Hz
    rate-loop tick (1 ms cost the simulator 5 physics steps per tick; tests/test_physics.py
    holds at both)."""
    mavlink: EndpointConfig | None = None
    """Set: vehicles are reached through PX4-compatible MAVLink endpoints (MAVSDK agents);
    Zenoh commands are then only recorded, for the MAVSDK latency."""


@dataclass
class CommandStats:
    latencies_ms: list[float] = field(default_factory=list)
    """Bearing stamp at the simulator -> command built on it arriving at the vehicle."""
    mavsdk_latencies_ms: list[float] = field(default_factory=list)
    """Command built by the agent -> its SET_ATTITUDE_TARGET received here (mavlink mode)."""
    received: int = 0
    failsafes: int = 0


def _built_on_a_bearing(source_bearing_s: float, built_s: float) -> bool:
    """A command counts in the bearing -> command latency only if a bearing went into it:
    one built on none (an emergency stop's braking command, a step without bearings)
    carries its build time as its source stamp (or 0)."""
    return source_bearing_s > 0 and source_bearing_s != built_s


class SimProcess:
    def __init__(self, spec: FormationSpec, start_positions: np.ndarray, start_yaws: np.ndarray,
                 bus: Bus, params: VehicleParams, options: SimOptions) -> None:
        self.spec = spec
        self.ids = list(spec.ids)
        self.edges = spec.edges.copy()
        self._wanted, self._edges_of = self._by_observer(self.edges)
        """Per vehicle index: the ids it should measure (a frame's `missing` are those it
        did not see) and its rows of the edges, made when the edges change, not per frame."""
        self.bus = bus
        self.params = params
        self.options = options
        self.swarm = SimulatedSwarm(params, spec.n, physics_dt_s=options.physics_dt_s,
                                    seed=options.seed, noise=options.noise)
        self.swarm.reset_hover(start_positions, start_yaws)
        self.rng = np.random.default_rng(options.seed + 1)
        self.detection_rng = np.random.default_rng([options.seed, 1019])
        """The detections' own noise stream: the bearings' stays the same with them on."""
        self.stats = CommandStats()
        self.loop = RealTimeLoop(options.tick_s / options.speed,
                                 max_lag_s=options.max_catch_up_s / options.speed)
        """run()'s real-time loop: overruns and slipped time, in the stats."""
        self._lock = threading.Lock()
        self._last_command_s = np.full(spec.n, -np.inf)
        self._failsafe = np.zeros(spec.n, bool)
        self._crash_logged = np.zeros(spec.n, bool)
        self._contacts_logged = 0
        self._pending: dict[int, ThrustRates] = {}
        self._setpoint_matcher = SetpointMatcher()
        """mavsdk: the agents' command records (sim/<id>/command) against MAVLink setpoints."""
        self.endpoint: MavlinkEndpoint | None = None
        if options.mavlink is not None:
            self.endpoint = MavlinkEndpoint(self.swarm, params, spec.n, options.mavlink)
            self.endpoint.add_setpoint_listener(self._on_mavlink_setpoint)
        self._biases = np.radians(np.asarray(options.yaw_bias_deg or [0.0] * spec.n, float))
        self._publishers = self._declare()
        bus.subscribe(keys.expr(bus.swarm, keys.Kind.SIM_COMMAND), m.VehicleCommand,
                      self._on_command)
        bus.subscribe(keys.gs_formation(bus.swarm), m.FormationRef, self._on_formation)
        bus.declare_token(keys.sim_alive(bus.swarm))

    def _declare(self) -> dict:
        swarm = self.bus.swarm
        return {
            "bearings": [self.bus.publisher(keys.sim_bearings(swarm, i), m.SimBearings)
                         for i in self.ids],
            "mocap": self.bus.publisher(keys.sim_mocap(swarm), m.MocapFrame),
        }

    def _on_command(self, msg: m.VehicleCommand, key: str) -> None:
        agent_id = keys.agent_id_in_key(key, self.bus.swarm)
        if agent_id not in self.ids or msg.agent_id != agent_id:
            self.bus.rejects.reject(key, f"command for agent {msg.agent_id} on {key}")
            return
        now = time.time()
        with self._lock:
            index = self.ids.index(agent_id)
            if self.endpoint is not None:
                record = CommandRecord(msg.setpoint_stamp_ms, msg.built_stamp_s,
                                       msg.source_bearing_stamp_s)
                self._record_mavsdk_latency(self._setpoint_matcher.on_record(index, record))
                return
            self._pending[index] = ThrustRates(msg.thrust_n, np.asarray(msg.rates_body))
            self._last_command_s[index] = now
            self.stats.received += 1
            if _built_on_a_bearing(msg.source_bearing_stamp_s, msg.built_stamp_s):
                self.stats.latencies_ms.append(1e3 * (now - msg.source_bearing_stamp_s))

    def _on_mavlink_setpoint(self, index: int, setpoint: RateSetpoint) -> None:
        """Match a MAVLink setpoint to the agent's record of it by stamp, for latency
        (simulator/setpoint_match.py)."""
        with self._lock:
            self.stats.received += 1
            self._record_mavsdk_latency(self._setpoint_matcher.on_setpoint(
                index, Setpoint(setpoint.time_boot_ms, time.time())))

    def _record_mavsdk_latency(self, match: Match | None) -> None:
        if match is None:
            return
        self.stats.mavsdk_latencies_ms.append(1e3 * (match.received_s - match.record.built_s))
        if _built_on_a_bearing(match.record.source_bearing_s, match.record.built_s):
            self.stats.latencies_ms.append(
                1e3 * (match.received_s - match.record.source_bearing_s))

    def _by_observer(self, edges: np.ndarray
                     ) -> tuple[list[tuple[int, ...]], list[np.ndarray]]:
        rows = [np.flatnonzero(edges[:, 0] == index) for index in range(len(self.ids))]
        return [tuple(self.ids[int(j)] for j in edges[r, 1]) for r in rows], rows

    def _on_formation(self, msg: m.FormationRef, _key: str) -> None:
        if set(msg.ids) != set(self.ids):
            LOG.warning("formation %r has agents %s, simulating %s", msg.name, msg.ids,
                        self.ids)
            return
        with self._lock:
            self.edges = np.array([[self.ids.index(i), self.ids.index(j)]
                                   for i, j in msg.edges], int).reshape(-1, 2)
            self._wanted, self._edges_of = self._by_observer(self.edges)

    def apply_commands(self, now: float) -> None:
        with self._lock:
            for index, command in self._pending.items():
                self.swarm.command_thrust_rates(index, command)
                self._failsafe[index] = False
            self._pending.clear()
            stale = (now - self._last_command_s > self.options.command_timeout_s) \
                & np.isfinite(self._last_command_s) & ~self._failsafe
            for stale_index in np.flatnonzero(stale):
                self.swarm.command_failsafe_hold(int(stale_index))
                self._failsafe[stale_index] = True
                self.stats.failsafes += 1
                LOG.warning("vehicle %d: no command for %.1f s, failsafe hold",
                            self.ids[stale_index], self.options.command_timeout_s)

    def log_new_crashes(self) -> None:
        new = self.swarm.crashed() & ~self._crash_logged
        for index in np.flatnonzero(new):
            LOG.warning("vehicle %d crashed at t=%.2f s at %s", self.ids[index],
                        self.swarm.time_s, np.round(self.swarm.positions_world[index], 2))
        self._crash_logged |= new
        contacts = self.swarm.contacts()
        for contact in contacts[self._contacts_logged:]:
            LOG.warning("vehicles %d and %d collided at t=%.2f s (%.2f m apart)",
                        self.ids[contact.a], self.ids[contact.b], contact.time_s,
                        contact.distance_m)
        self._contacts_logged = len(contacts)

    def frame_offsets_s(self) -> np.ndarray:
        """When in each frame period each vehicle's frame is due: spread evenly over the
        period (vehicle k at k / n of it), so that the agents' steps, which the frames
        release, do not all want the CPU at once when the swarm shares a machine."""
        return np.arange(len(self.ids)) / (len(self.ids) * self.options.bearing_hz)

    def publish_frames(self, indices: np.ndarray) -> None:
        """One SimBearings per vehicle in `indices`: its emulated bearings and its onboard
        state (with the optional yaw-estimate bias), the sensor frame that releases its
        agent's step, stamped when it is built (after the physics it reports)."""
        o = self.options
        sigma = self.params.noise_bearing if o.bearing_noise is None else o.bearing_noise
        with self._lock:
            edges, wanted, edges_of = self.edges, self._wanted, self._edges_of
        swarm = self.swarm
        now = time.time()
        observing = edges[np.concatenate([edges_of[i] for i in indices.tolist()])]
        measured = emulate_bearings(swarm.positions_world, swarm.quaternions, observing,
                                    frame=o.bearing_frame, noise_sigma=sigma if o.noise else 0.0,
                                    dropout=o.dropout, fov_deg=o.fov_deg, rng=self.rng,
                                    stamp_s=now)
        crashed = swarm.crashed()
        own_of = by_observer(measured)
        detected = self._detections(indices, sigma if o.noise else 0.0, now)
        ids, publishers, biases = self.ids, self._publishers["bearings"], self._biases
        for index, sensed in zip(indices.tolist(), swarm.sensed_states(indices), strict=True):
            own = own_of.get(index, [])
            targets = tuple(ids[x.target] for x in own)
            state = apply_yaw_bias(sensed, float(biases[index]))
            q = state.quaternion
            publishers[index].put_trusted(  # its receiver checks every field (decode)
                agent_id=ids[index], targets=targets,
                bearings=np.array([x.bearing for x in own]).reshape(-1, 3),
                frame=o.bearing_frame, measured_stamp_s=now,
                missing=tuple(t for t in wanted[index] if t not in targets),
                quaternion=q / math.sqrt(float(q @ q)),
                rates_body=state.rates_body_rad_s, velocity_world=state.velocity_world_m_s,
                accel_body=state.accel_body_m_s2, armed=not bool(crashed[index]),
                **detected.get(index, {}))

    def _detections(self, indices: np.ndarray, sigma: float, now: float
                    ) -> dict[int, dict[str, object]]:
        """SimBearings' detection fields per observer in `indices` (none unless
        camera_detections with a camera)."""
        o = self.options
        if not o.camera_detections or o.fov_deg is None:
            return {}
        swarm, ids = self.swarm, self.ids
        seen = emulate_detections(swarm.positions_world, swarm.quaternions, o.fov_deg,
                                  noise_sigma=sigma,
                                  range_noise=DETECTION_RANGE_NOISE if o.noise else 0.0,
                                  rng=self.detection_rng, stamp_s=now,
                                  observers=indices)
        out: dict[int, dict[str, object]] = {}
        seen_by = by_observer(seen)
        for index in indices.tolist():
            mine = seen_by.get(index, [])
            out[index] = {"detected": tuple(ids[d.target] for d in mine),
                          "detected_bearings": np.array([d.bearing_body for d in mine]
                                                        ).reshape(-1, 3),
                          "detected_ranges_m": np.array([d.distance_m for d in mine])}
        return out

    def publish_mocap(self) -> None:
        yaws = np.asarray(yaw_from_quaternion(self.swarm.quaternions), float)
        self._publishers["mocap"].put(ids=tuple(self.ids),
                                      positions=self.swarm.positions_world.copy(),
                                      yaws=yaws, missing=())

    def run(self, stop: threading.Event, duration_s: float | None = None,
            stats_path: Path | None = None) -> None:
        """Advance in real time (x speed) until stop; publish at the configured rates; with
        a stats_path, write the stats there every STATS_EVERY_S of loop time (a benchmark
        reads the slip over its own window from them).

        One transport.realtime loop: every tick_s the commands are applied, the physics is
        advanced to the loop's time (a lag beyond max_catch_up_s is dropped and counted in
        the loop's slipped_s, never caught up in one burst) and what is due is published."""
        o = self.options
        frame_period, mocap_period = 1 / o.bearing_hz, 1 / o.mocap_hz
        frame_due = self.frame_offsets_s()
        mocap_due = stats_due = 0.0

        def tick() -> bool:
            nonlocal mocap_due, stats_due
            if self.endpoint is not None:
                self.endpoint.pump(time.monotonic())
            else:
                self.apply_commands(time.time())
            lag = self.loop.loop_time_s() * o.speed - self.swarm.time_s
            if lag > 0.0:
                self.swarm.advance(lag)
            t = self.swarm.time_s
            due = np.flatnonzero(frame_due <= t + FRAME_DUE_TOLERANCE_S)
            if len(due):
                self.log_new_crashes()
                self.publish_frames(due)
                frame_due[due] += frame_period
                behind = np.maximum(np.ceil((t - frame_due) / frame_period), 0.0)
                frame_due[:] += behind * frame_period  # after a stall: skipped, phases kept
            if t >= mocap_due:
                self.publish_mocap()
                mocap_due = t + mocap_period
            if stats_path is not None and self.loop.loop_time_s() >= stats_due:
                self.write_stats(stats_path)
                stats_due = self.loop.loop_time_s() + STATS_EVERY_S
            return duration_s is None or t < duration_s

        self.loop.run(stop, tick)

    def close(self) -> None:
        if self.endpoint is not None:
            self.endpoint.close()

    def stats_summary(self) -> SimStats:
        s, loop = self.stats, self.loop
        return SimStats(
            commands_received=s.received, failsafes=s.failsafes,
            rejected_messages=self.bus.rejects.total,
            latency_ms_p50=percentile(s.latencies_ms, 50),
            latency_ms_p99=percentile(s.latencies_ms, 99),
            mavsdk_latency_ms_p50=percentile(s.mavsdk_latencies_ms, 50),
            mavsdk_latency_ms_p99=percentile(s.mavsdk_latencies_ms, 99),
            crashed=tuple(int(self.ids[k]) for k in np.nonzero(self.swarm.crashed())[0]),
            collisions=tuple((c.time_s, int(self.ids[c.a]), int(self.ids[c.b]))
                             for c in self.swarm.contacts()),
            closest_approach=self._closest_approach(),
            overruns=loop.overruns, slipped_s=loop.slipped_s * self.options.speed)

    def _closest_approach(self) -> tuple[float, int, int, float] | None:
        closest = self.swarm.closest_approach()
        return None if closest is None else (closest.time_s, int(self.ids[closest.a]),
                                             int(self.ids[closest.b]), closest.distance_m)

    def write_stats(self, path: Path) -> None:
        """The stats as JSON, replaced atomically (a reader never sees half a file)."""
        partial = path.with_name(path.name + ".partial")
        partial.write_text(self.stats_summary().to_json())
        partial.replace(path)

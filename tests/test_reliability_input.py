"""Hostile input: controller outputs for any decoded input, replays, and a flood on a flying swarm.

In-process (fast): AgentProcess.tick with both controllers over hypothesis-drawn decoded
states and bearings -> the command handed to the vehicle is finite and inside the bounds;
the one clamp (CommandGate) is total, and what passes it is a valid PX4 setpoint;
out-of-order and replayed streams are rejected and counted. Multi-process: a swarm flies
while another process publishes 10 000 hostile messages on every subscribed key; see
docs/reliability.md.
"""

from __future__ import annotations

import json
import math
import subprocess
import threading
import time
from pathlib import Path
from typing import Any, cast

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from agent.command import CommandBounds, CommandGate
from agent.core import AgentCore, AgentCoreConfig
from agent.process import AgentLoopConfig, AgentProcess
from agent.vehicle import CommandStamp, OffboardExit, VehicleStatus
from formation.metrics import THRESHOLD_DEG
from formation.spec import load_formation, resolve_formation
from formation.types import ThrustRates, VehicleState
from formation.vehicle import VehicleParams
from launcher.estop_probe import BrakingWatch
from protocol import FormationRef, GsHeartbeat, RejectCounter, SequenceTracker, encode, receive
from protocol import messages as m
from protocol.messages import Stamper
from tests.conftest import free_port
from tests.swarm_harness import PYTHON, REPO, TestSwarm, agent_flood_keys, wait_for
from transport.bus import Bus

pytestmark = pytest.mark.serial

PARAMS = VehicleParams()
BOUNDS = CommandBounds.of(PARAMS)
LIMITS = np.asarray(BOUNDS.rates_max_rad_s)
SPEC = load_formation(resolve_formation("fig4-3"))
within_bounds = BOUNDS.contains


# --- in-process fakes ---------------------------------------------------------------------------

class FakePublisher:
    def __init__(self, message_type: type[m.Message]) -> None:
        self.message_type = message_type
        self.stamper = Stamper("agent/0")
        self.sent: list[m.Message] = []

    def put(self, **fields) -> m.Message:
        msg = self.message_type(**fields, **self.stamper.header())  # validates, as on the bus
        self.sent.append(msg)
        return msg


class FakeSubscription:
    def __init__(self, bus: FakeBus, key_expr: str) -> None:
        self.bus, self.key_expr = bus, key_expr

    def drain(self) -> int:
        """The tests call the callbacks themselves: nothing is ever queued here."""
        return 0

    def undeclare(self) -> None:
        self.bus.callbacks.pop(self.key_expr, None)


class FakeBus:
    """What AgentProcess needs of a Bus, without Zenoh."""

    swarm = "t"

    def __init__(self) -> None:
        self.rejects = RejectCounter()
        self.callback_errors = 0
        self.ignored = 0
        self.received = 0
        self.callbacks: dict[str, object] = {}

    def publisher(self, key: str, message_type: type[m.Message]) -> FakePublisher:
        return FakePublisher(message_type)

    def subscribe(self, key_expr: str, _message_type, callback,
                  accept_key=None, *, polled: bool = False,
                  capacity: int = 16) -> FakeSubscription:
        self.callbacks[key_expr] = callback
        return FakeSubscription(self, key_expr)

    def declare_token(self, _key: str) -> None: ...

    def watch_liveliness(self, *_args) -> None: ...


def fake_bus() -> Bus:
    """A FakeBus where a Bus is expected (it has what AgentProcess uses of one)."""
    return cast(Bus, FakeBus())


def sent_statuses(process: AgentProcess) -> list[m.AgentStatus]:
    """The statuses a process on a fake_bus() published."""
    publisher = cast(FakePublisher, process._publish["status"])
    return cast(list[m.AgentStatus], publisher.sent)


IN_OFFBOARD = VehicleStatus(link_ok=True, mode="offboard", armed=True, offboard=True,
                            offboard_exit=OffboardExit.NONE, sends=0, watchdog_trips=0,
                            link_losses=0, offboard_resumes=0)


class FakeVehicle:
    commands_on_bus = True
    link_ok = True
    mode = "offboard"

    def __init__(self) -> None:
        self.current: VehicleState | None = None
        self.sent: list[tuple[float, ThrustRates]] = []

    def state(self) -> VehicleState | None:
        return self.current

    def send(self, command: ThrustRates, stamp: CommandStamp) -> int:
        self.sent.append((time.monotonic(), command))
        return 0

    def autopilot_hold(self) -> None: ...

    def land(self) -> None: ...

    def start(self, timeout_s: float, cancel: threading.Event | None = None) -> None: ...

    def resume_offboard(self, timeout_s: float) -> None: ...

    def shutdown(self) -> None: ...

    def status(self) -> VehicleStatus:
        return IN_OFFBOARD


def formation_message() -> FormationRef:
    return FormationRef(version=1, name=SPEC.name, ids=tuple(SPEC.ids),
                        edges=tuple((int(i), int(j)) for i, j in SPEC.edge_ids()),
                        desired_bearings=SPEC.desired_bearings(),
                        desired_positions=SPEC.positions, scale=1.0,
                        sender="gs", seq=0, stamp_s=time.time())


_NMPC: dict[tuple[tuple[str, Any], ...], Any] = {}


def make_process(controller: str, **nmpc_options) -> tuple[AgentProcess, FakeVehicle]:
    nmpc = None
    if controller == "mpc":
        from agent.nmpc import BearingNmpc, NmpcConfig

        key = tuple(sorted(nmpc_options.items()))
        if key not in _NMPC:
            _NMPC[key] = BearingNmpc(NmpcConfig(**nmpc_options), PARAMS)
        nmpc = _NMPC[key]
        nmpc.reset()
    core = AgentCore(SPEC.ids[0], PARAMS, AgentCoreConfig(controller=controller), nmpc)
    vehicle = FakeVehicle()
    process = AgentProcess(core, fake_bus(), vehicle, AgentLoopConfig(autostart=True))
    process._on_formation(formation_message(), "formation/t/gs/formation")
    return process, vehicle


unit_vectors = st.tuples(*[st.floats(-1, 1)] * 3).filter(
    lambda v: np.linalg.norm(v) > 0.1).map(lambda v: np.array(v) / np.linalg.norm(v))
quaternions = st.tuples(*[st.floats(-1, 1)] * 4).filter(
    lambda q: np.linalg.norm(q) > 0.1).map(lambda q: np.array(q) / np.linalg.norm(q))
vec = lambda bound: st.tuples(*[st.floats(-bound, bound)] * 3).map(np.array)  # noqa: E731

DECODED = settings(max_examples=60, deadline=None,
                   suppress_health_check=[HealthCheck.too_slow])


@pytest.mark.parametrize("controller", ["mpc", "rigidity"])
@DECODED
@given(q=quaternions, rates=vec(1e3), velocity=vec(1e3), accel=vec(1e4),
       own=st.lists(unit_vectors, min_size=0, max_size=2),
       observed=st.lists(unit_vectors, min_size=0, max_size=2),
       neighbour_yaw=st.floats(-2 * math.pi, 2 * math.pi), age=st.floats(0.0, 1.0))
def test_any_decoded_input_gives_a_finite_bounded_vehicle_command(
        controller, q, rates, velocity, accel, own, observed, neighbour_yaw, age) -> None:
    """Anything the decoders let through (protocol bounds) -> a finite, clamped command."""
    process, vehicle = make_process(controller)
    now = time.time()
    vehicle.current = VehicleState(stamp_s=now - age, quaternion=q, rates_body_rad_s=rates,
                                   velocity_world_m_s=velocity, accel_body_m_s2=accel)
    me = SPEC.ids[0]
    assert process.core.reference is not None
    targets = process.core.reference.out_neighbours(me)[:len(own)]
    process.core.on_own_bearings(targets, np.array(own[:len(targets)]).reshape(-1, 3), now)
    for k, observer in enumerate(process.core.reference.in_neighbours(me)[:len(observed)]):
        process.core.on_neighbour_bearings(observer, [me], observed[k].reshape(1, 3), [now])
        process.core.on_neighbour_yaw(observer, neighbour_yaw, now)
    for _ in range(3):
        process.tick(time.time())
    assert len(vehicle.sent) >= 3
    for _, command in vehicle.sent:
        assert within_bounds(command), command


finite_or_not = st.floats(allow_nan=True, allow_infinity=True)


@settings(max_examples=300, deadline=None)
@given(st.tuples(finite_or_not, finite_or_not, finite_or_not, finite_or_not))
def test_the_one_clamp_is_total_and_counts_what_it_changed(values) -> None:
    gate = CommandGate(PARAMS)
    command = ThrustRates(values[0], np.array(values[1:]))
    safe = gate(command)
    assert within_bounds(safe)
    changed = gate.replaced_nonfinite + gate.clamped
    assert changed == (0 if within_bounds(command) else 1)
    if changed == 0:
        assert safe is command


@settings(max_examples=300, deadline=None)
@given(st.tuples(finite_or_not, finite_or_not, finite_or_not, finite_or_not))
def test_what_passes_the_clamp_is_a_valid_px4_setpoint(values) -> None:
    """The mavsdk backend only converts: after the gate, finite FRD rates within the limits
    and a normalised thrust in [0, 1]."""
    from agent.vehicle_mavsdk import MavsdkConfig, MavsdkVehicle

    vehicle = MavsdkVehicle(PARAMS, MavsdkConfig())
    gate = CommandGate(PARAMS)
    rate = vehicle._attitude_rate(gate(ThrustRates(values[0], np.array(values[1:]))))
    deg = np.array([rate.roll_deg_s, rate.pitch_deg_s, rate.yaw_deg_s])
    assert np.all(np.isfinite(deg)) and math.isfinite(rate.thrust_value)
    assert np.all(np.abs(np.radians(deg)) <= LIMITS + 1e-9)
    assert 0.0 <= rate.thrust_value <= 1.0


@settings(max_examples=200, deadline=None)
@given(st.permutations(list(range(30))), st.lists(st.integers(0, 29), max_size=20))
def test_out_of_order_and_replayed_streams_are_rejected_and_counted(order, replays) -> None:
    """receive(): whatever the arrival order, no seq is accepted twice or after a newer one,
    and every message not accepted is counted."""
    messages = [GsHeartbeat(sender="agent/1", seq=s, stamp_s=1e9 + 0.01 * s)
                for s in range(30)]
    tracker, rejects = SequenceTracker(), RejectCounter()
    arrivals = [messages[i] for i in order] + [messages[i] for i in replays]
    accepted = [msg.seq for msg in arrivals
                if receive(encode(msg), GsHeartbeat, key="k", tracker=tracker, rejects=rejects)]
    assert accepted == sorted(set(accepted))  # strictly increasing: nothing old, no replay
    assert len(accepted) + rejects.total == len(arrivals)
    assert rejects.count("k") == rejects.total == tracker.rejected


# --- the flood ----------------------------------------------------------------------------------

FLOOD_COUNT = 10_000


def test_swarm_survives_a_hostile_flood_and_an_estop_gets_through(tmp_path: Path) -> None:
    """10 000 hostile messages on every subscribed key while 3 agents fly:
    nothing dies, every rejection is counted, the formation converges (<= 5 deg), every
    vehicle command stays finite and bounded; then 300 commands + 1 emergency stop under
    the flood: every agent reaches 'emergency'."""
    with TestSwarm(tmp_path, 3, router_port=free_port(), swarm="flood") as swarm:
        swarm.start()
        obs = swarm.observer()
        assert obs.wait_flying(3, 90.0), swarm.procs.log("agent-0")[-2000:]
        t_start = time.monotonic()
        time.sleep(2.0)
        before = {i: obs.last_status(i).rejected_messages for i in SPEC.ids}
        out = tmp_path / "flood.json"
        flooder = swarm.procs.spawn("flood", [
            PYTHON, "-m", "tests.swarm_harness", "flood", swarm.endpoint, "flood",
            ",".join(map(str, SPEC.ids)), str(FLOOD_COUNT), "1000", "1", str(out), "peer"])
        t_flood = time.time()
        assert wait_for(lambda: flooder.poll() is not None, 60.0), "flooder hung"
        assert flooder.returncode == 0, swarm.procs.log("flood")
        t_end = time.time()
        settled = wait_for(lambda: obs.error_deg(window_s=1.0) <= THRESHOLD_DEG, 15.0, 0.2)
        settle_s = time.time() - t_end
        flood_error = obs.error_deg(window_s=1.0)
        sent = json.loads(out.read_text())["sent"]
        time.sleep(1.0)  # statuses at 5 Hz
        alive = {name: swarm.procs.alive(name) for name in ("sim", "gs", *[
            f"agent-{i}" for i in SPEC.ids])}
        rejected = {i: obs.last_status(i).rejected_messages - before[i] for i in SPEC.ids}
        expected = {i: sum(sent.get(k, 0) for k in agent_flood_keys("flood", i, SPEC.ids))
                    for i in SPEC.ids}
        errors_during = obs.errors_since(t_flood, t_end)
        # emergency stop under a flood, among many other commands
        from protocol import keys

        operator = obs.bus.publisher(keys.gs_command("flood"), m.Command)
        braking = BrakingWatch(obs.bus)
        flooder = swarm.procs.spawn("flood2", [
            PYTHON, "-m", "tests.swarm_harness", "flood", swarm.endpoint, "flood",
            ",".join(map(str, SPEC.ids)), "3000", "1000", "2", str(tmp_path / "f2.json"),
            "peer"])
        time.sleep(3.5)
        for k in range(300):
            operator.put(command="start" if k % 2 else "hold", target="all")
        t_stop = time.time()
        operator.put(command="emergency_stop", target="all")
        for _ in range(100):
            operator.put(command="start", target="all")
        estop = braking.wait(t_stop, SPEC.ids, 3.0)  # each vehicle's braking command
        reached = obs.wait_modes({"emergency"}, SPEC.ids, 3.0)
        latency = time.time() - t_stop
        print(f"flight {time.monotonic() - t_start:.1f} s")
        flooder.wait(30.0)
        stats_ok = all(swarm.procs.alive(n) for n in alive)
        swarm.stop()
        sim_stats = swarm.sim_stats()
        gs_log = swarm.procs.log("gs")
    print(f"flood: sent {sum(sent.values())}, rejected per agent {rejected} (expected "
          f"{expected}), error during flood {error_deg_of(errors_during):.2f} deg, after "
          f"{flood_error:.2f} deg ({settle_s:.1f} s after), sim rejected "
          f"{sim_stats.get('rejected_messages')}, "
          f"estop -> braking command at each vehicle (ms) "
          f"{ {i: None if v is None else round(1e3 * v, 1) for i, v in estop.items()} }, "
          f"statuses all 'emergency' in < {latency:.2f} s, commands checked "
          f"{sum(len(v) for v in obs.commands.values())}")
    assert all(alive.values()) and stats_ok, alive
    assert sum(sent.values()) == FLOOD_COUNT
    for i in SPEC.ids:
        assert rejected[i] == expected[i], (i, rejected, expected)
    assert sim_stats["rejected_messages"] >= sum(
        v for k, v in sent.items() if k.endswith("/command") or k.endswith("gs/formation"))
    assert "sim/mocap: rejected message" in gs_log
    assert settled and flood_error <= THRESHOLD_DEG
    assert reached, {i: obs.modes.get(i) for i in SPEC.ids}
    assert all(v is not None for v in estop.values()), estop  # every vehicle braked
    assert not obs.bad_commands, obs.bad_commands[:5]
    assert sum(len(v) for v in obs.commands.values()) > 1000


def error_deg_of(errors: np.ndarray) -> float:
    from formation.metrics import error_to_angle_deg

    return float(error_to_angle_deg(float(np.max(errors)))) if len(errors) else float("nan")


def test_flooder_payloads_are_all_rejected() -> None:
    """The flood's generator only makes payloads the decoders reject (so counts must match)."""
    import random
    from collections import defaultdict

    from protocol import ProtocolError, decode, keys
    from tests.swarm_harness import _samples, flood_keys, hostile_payload

    rng, samples = random.Random(3), _samples()
    seen: dict[str, int] = defaultdict(int)
    for key in flood_keys("x", [0, 1]):
        kind, _ = keys.parse_key(key, "x")
        for _ in range(60):
            attack, payload = hostile_payload(key, "x", rng, samples, {})
            seen[attack] += 1
            with pytest.raises(ProtocolError):
                decode(payload, keys.schema_for(kind))
    assert set(seen) >= {"bytes", "type", "nan", "unit", "version"}


def test_harness_runs_from_the_repo() -> None:
    result = subprocess.run([PYTHON, "-m", "tests.swarm_harness", "nope"], cwd=REPO,
                            capture_output=True, text=True, timeout=60)
    assert result.returncode != 0 and "unknown harness command" in result.stderr

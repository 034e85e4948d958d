"""The ground station end to end: real processes, real Zenoh, a real SDL virtual joystick.

1. joystick -> gs/motion -> a separate subscriber process decoding MotionRef like an agent;
2. a 3-agent swarm: a steady pilot push under the arena autopilot stays in the arena, then
   the emergency-stop button holds every agent within 100 ms;
3. a scripted three-formation sequence flown by a 3-agent swarm, recorded, plotted, reported;
4. bad mapping / sequence / arena / script files: exit code 2 and one line naming the field.
"""

from __future__ import annotations

import io
import json
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import IO

import numpy as np
import pytest
import zenoh
from rich.console import Console

from formation.metrics import within_threshold
from formation.spec import load_formation, resolve_formation
from groundstation.autopilot import default_arena_path, load_arena
from groundstation.flight_log import load_flight
from groundstation.input_mapping import default_mapping_path, load_mapping, shape_axis
from groundstation.inputs import joystick_input
from groundstation.joystick import VirtualJoystick
from groundstation.monitor import snapshot
from groundstation.monitor_view import render_monitor
from groundstation.pilot import FlightDirector
from groundstation.process import GroundStation
from groundstation.recorder_process import SwarmRecorder
from groundstation.recording import recording_schemas
from launcher.swarm import SwarmPlan, formation_command, run_swarm
from protocol import keys
from protocol import messages as m
from protocol.codec import decode
from tests.conftest import REPO, free_port
from tests.swarm_harness import wait_for
from transport.session import open_bus, swarm_router_config
from transport.zenoh_config import open_session

pytestmark = pytest.mark.serial

PUSH_STICK = 0.56
"""Stick deflection giving about 1 m/s on the shipped mapping's vy axis (the paper's sweeps)."""
DATA = Path(__file__).resolve().parent / "data"
ENV = dict(os.environ, PYTHONUNBUFFERED="1")

PROBE = """
import json, sys, threading, time
from agent.messages_io import motion_from_message
from protocol import keys, messages as m
from transport.session import open_bus
swarm, endpoint = sys.argv[1], sys.argv[2]
bus = open_bus(swarm, "probe", connect=[endpoint])
lock = threading.Lock()
def out(**kw):
    with lock:
        print(json.dumps(dict(kw, t=time.time())), flush=True)
def on_motion(msg, _key):
    mo = motion_from_message(msg)
    out(kind="motion", v=list(mo.velocity_world), yaw=mo.yaw_rate_rad_s)
bus.subscribe(keys.gs_motion(swarm), m.MotionRef, on_motion)
bus.subscribe(keys.gs_command(swarm), m.Command, lambda msg, _k: out(kind="command",
              command=msg.command))
bus.subscribe(keys.gs_formation(swarm), m.FormationRef, lambda msg, _k: out(
              kind="formation", name=msg.name, version=msg.version))
out(kind="ready")
sys.stdin.read()
bus.close()
"""


def lines_of(stream: IO[str]) -> queue.Queue:
    q: queue.Queue = queue.Queue()

    def pump() -> None:
        for line in stream:
            q.put(line)

    threading.Thread(target=pump, daemon=True).start()
    return q


def run_scenario(station: GroundStation, director: FlightDirector,
                 steps: list[tuple[float, Callable[[float], bool]]], timeout_s: float) -> None:
    """Run the gs loop in this thread (pygame's); steps[k] = (at s, action(elapsed) -> bool
    done); an action is called every tick from its time on until it returns True."""
    stop = threading.Event()
    t0 = time.monotonic()
    pending = list(steps)

    def on_tick(now: float) -> None:
        elapsed = time.monotonic() - t0
        director.tick(now)
        while pending and elapsed >= pending[0][0]:
            if not pending[0][1](elapsed):
                break
            pending.pop(0)
        if not pending or elapsed > timeout_s:
            stop.set()

    station.run(stop, on_tick)
    modes = {k: v.mode for k, v in station.view.statuses.items()}
    assert not pending, (f"scenario timed out with {len(pending)} of {len(steps)} steps left; "
                         f"alive {sorted(station.view.alive)}, modes {modes}, "
                         f"{director.state}")


# ---------------------------------------------------------------------------- 1
def test_joystick_reaches_the_agents_motion_reference_in_another_process():
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    swarm = "joy"
    router = open_session(swarm_router_config([endpoint]))
    probe = subprocess.Popen([sys.executable, "-c", PROBE, swarm, endpoint], cwd=REPO, env=ENV,
                             stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    bus = None
    sticks: list[VirtualJoystick] = []
    try:
        assert probe.stdout is not None
        lines = lines_of(probe.stdout)
        assert json.loads(lines.get(timeout=60))["kind"] == "ready"
        mapping = load_mapping(default_mapping_path())
        stick = VirtualJoystick(axes=6, buttons=12)
        stick.attach()
        bus = open_bus(swarm, "gs", connect=[endpoint])
        specs = [load_formation(resolve_formation(n)) for n in ("fig4-3", "triangle")]
        station = GroundStation(bus, specs[0])
        director = FlightDirector(station, specs, joystick_input(None))
        marks: dict[str, float] = {}
        screens: list[str] = []
        sticks.append(stick)

        def mark(name: str, action: Callable[[], object] | None = None
                 ) -> Callable[[float], bool]:
            def step(_elapsed: float) -> bool:
                if action:
                    action()
                marks[name] = time.time()
                return True
            return step

        def screen(_elapsed: float) -> bool:
            console = Console(record=True, width=110, color_system=None, file=io.StringIO())
            console.print(render_monitor(snapshot(station, director)))
            screens.append(console.export_text())
            return True

        def reattach() -> None:
            sticks.append(VirtualJoystick(axes=6, buttons=12))
            sticks[-1].attach()
            sticks[-1].set_axis(4, 1.0)   # right stick full down: -vx

        def push() -> None:
            stick.set_axis(4, -1.0)
            stick.set_axis(3, -0.5)

        def release(_elapsed: float) -> bool:
            sticks[-1].set_button(0, False)
            sticks[-1].set_button(5, False)
            return True

        run_scenario(station, director, [
            (2.0, mark("push", push)),
            (3.5, mark("unplug", stick.detach)),
            (4.0, screen),
            (5.0, mark("replug", reattach)),
            (6.0, mark("takeoff", lambda: sticks[-1].set_button(0, True))),
            (6.2, mark("next", lambda: sticks[-1].set_button(5, True))),
            (6.4, release),
            (7.5, lambda _e: True),
        ], timeout_s=30.0)
    finally:
        for each in sticks:
            each.detach()  # never leave a virtual joystick for the next test
        if probe.stdin is not None:
            probe.stdin.close()
        probe.wait(20)
        if bus is not None:
            bus.close()
        router.close()
    got = [json.loads(line) for line in list(lines.queue)]
    motions = [(g["t"], g["v"][0], g["v"][1]) for g in got if g["kind"] == "motion"]
    # a changed motion goes at once, an unchanged one at the 10 Hz keep-alive (GsOptions):
    # never as long a gap as the agents' motion timeout (0.5 s), after which they would stop
    gaps = np.diff([t for t, _, _ in motions])
    assert len(motions) > 50 and float(np.max(gaps)) < 0.5, (len(motions), np.max(gaps))

    def window(a: str, b: str) -> list[tuple[float, float]]:
        return [(vx, vy) for t, vx, vy in motions if marks[a] + 0.2 < t < marks[b]]

    vy_half = shape_axis(-0.5, mapping.axes["vy"])
    pushed = window("push", "unplug")
    assert pushed and all(vx == pytest.approx(2.5, abs=1e-3) for vx, _ in pushed)
    assert all(vy == pytest.approx(vy_half, abs=1e-3) for _, vy in pushed) and vy_half > 0.8
    assert window("unplug", "replug") and all(v == (0.0, 0.0) for v in window("unplug",
                                                                              "replug"))
    assert "DISCONNECTED" in screens[0]
    replugged = window("replug", "takeoff")
    assert replugged and all(vx == pytest.approx(-2.5, abs=1e-3) for vx, _ in replugged)
    commands = [g["command"] for g in got if g["kind"] == "command"]
    assert commands[:1] == ["takeoff"]
    formations = [(g["name"], g["version"]) for g in got if g["kind"] == "formation"]
    assert ("triangle", 1) in formations and formations[0] == ("fig4-3", 0)


# ---------------------------------------------------------------------------- 2
def spawn(log_dir: Path, name: str, *args: str) -> subprocess.Popen:
    log = open(log_dir / f"{name}.log", "w")  # noqa: SIM115
    return subprocess.Popen(formation_command(*args), cwd=REPO, env=ENV, stdout=log,
                            stderr=subprocess.STDOUT, start_new_session=True)


def stop_all(children: list[subprocess.Popen]) -> None:
    for child in children:
        if child.poll() is None:
            os.killpg(child.pid, signal.SIGTERM)
    for child in children:
        try:
            child.wait(10)
        except subprocess.TimeoutExpired:
            os.killpg(child.pid, signal.SIGKILL)
            child.wait(5)


@pytest.mark.slow
def test_arena_keeps_a_pushed_swarm_inside_then_emergency_stop_holds_all(tmp_path):
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    swarm = "estop"
    spec_path = resolve_formation("fig4-3")
    spec = load_formation(spec_path)
    arena = load_arena(default_arena_path())
    common = ["--swarm", swarm, "--zenoh-connect", endpoint]
    router = open_session(swarm_router_config([endpoint]))
    children = [spawn(tmp_path, "sim", "sim", "--formation", str(spec_path), *common)]
    children += [spawn(tmp_path, f"agent-{i}", "agent", "--id", str(i), "--vehicle", "zenoh",
                       *common)
                 for i in spec.ids]
    bus = recorder = None
    commands: list[tuple[float, int, float]] = []
    stick = VirtualJoystick(axes=6, buttons=12)
    try:
        stick.attach()
        bus = open_bus(swarm, "gs", connect=[endpoint])

        def on_command(sample: zenoh.Sample) -> None:
            msg = decode(sample.payload.to_bytes(), m.VehicleCommand)
            commands.append((time.time(), msg.agent_id, float(msg.rates_body[2])))

        bus._subscribers.append(bus.session.declare_subscriber(
            keys.expr(swarm, keys.Kind.SIM_COMMAND), on_command))
        stick.set_axis(4, 0.0)   # SDL rests a virtual gamepad's trigger axes (4, 5) at -1
        recorder = SwarmRecorder(bus.session, swarm, tmp_path / "flight.mcap")  # diagnosis
        station = GroundStation(bus, spec)
        director = FlightDirector(station, [spec], joystick_input(None), arena=arena,
                                  start_when_alive=spec.n)
        view = station.view
        marks: dict[str, float] = {}
        worst = {"centroid_out": -np.inf, "agent_out": -np.inf, "max_y": -np.inf}

        def flying(_e: float) -> bool:
            modes = [s.mode for s in view.statuses.values()]
            return len(modes) == spec.n and all(mode == "flying" for mode in modes) \
                and director.state.arena_armed

        def push(_e: float) -> bool:
            stick.set_axis(3, -PUSH_STICK)   # right stick left: +vy 1 m/s, a pilot axis
            marks["push"] = time.monotonic()
            return True

        def watch(_e: float) -> bool:
            assert view.mocap is not None
            p = np.asarray(view.mocap.positions)
            c = p.mean(axis=0)
            worst["centroid_out"] = max(worst["centroid_out"], float(np.max(np.maximum(
                c - arena.inner_max, arena.inner_min - c))))
            worst["agent_out"] = max(worst["agent_out"], float(np.max(np.maximum(
                p - np.asarray(arena.box_max_m), np.asarray(arena.box_min_m) - p))))
            worst["max_y"] = max(worst["max_y"], float(p[:, 1].max()))
            return time.monotonic() - marks["push"] > 10.0

        def release(_e: float) -> bool:
            stick.set_axis(3, 0.0)
            assert not director.state.arena_hold, f"the push reached the margin: {worst}"
            return True

        def settled(_e: float) -> bool:
            assert view.mocap is not None
            worst["max_y_after"] = max(worst.get("max_y_after", -np.inf),
                                       float(np.asarray(view.mocap.positions)[:, 1].max()))
            assert not director.state.arena_hold, f"hold after the release: {worst}"
            return flying(_e) and time.monotonic() - marks["push"] > 12.0

        def estop(_e: float) -> bool:
            marks["estop"] = time.time()
            stick.set_button(6, True)
            return True

        def emergency(_e: float) -> bool:
            modes = [s.mode for s in view.statuses.values()]
            return all(mode == "emergency" for mode in modes) \
                and time.time() - marks["estop"] > 1.0

        run_scenario(station, director, [
            (0.0, flying), (0.0, lambda _e: marks.setdefault("flying", time.monotonic()) > 0),
            (0.0, lambda _e: time.monotonic() - marks["flying"] > 2.0),
            (0.0, push), (0.0, watch), (0.0, release),
            (0.0, settled),
            (0.0, estop), (0.0, emergency)], timeout_s=120.0)
        hold_note = director.state.note
    finally:
        stick.detach()  # never leave a virtual joystick for the next test
        if recorder is not None:
            recorder.close()
        if bus is not None:
            bus.close()
        stop_all(children)
        router.close()
    assert worst["centroid_out"] < 0.0, worst     # the centroid stayed inside the margin
    assert worst["agent_out"] < 0.0, worst        # and no agent left the arena
    assert worst["max_y"] > 2.0, worst            # the push did move the swarm toward +y
    latencies = {}
    for agent_id in spec.ids:
        after = [(t, rz) for t, a, rz in commands if a == agent_id and t >= marks["estop"]]
        first_level = next(t for t, rz in after if rz == 0.0)
        # level hover from then on (a control tick already running when the stop arrived
        # may still send one last NMPC command right after it)
        late = [(round(t - first_level, 3), rz) for t, rz in after
                if t > first_level + 0.06 and rz != 0.0]
        assert not late, (agent_id, late[:5])
        latencies[agent_id] = first_level - marks["estop"]
    assert max(latencies.values()) < 0.1, latencies
    assert hold_note == "EMERGENCY STOP"


# ---------------------------------------------------------------------------- 3
@pytest.mark.slow
def test_scripted_sequence_of_three_formations_is_flown_recorded_and_plotted(tmp_path):
    sequence = DATA / "sequence-3.toml"
    recording = tmp_path / "flight.mcap"
    spec_path = resolve_formation("fig4-3")
    plan = SwarmPlan(spec_path=spec_path, spec=load_formation(spec_path), duration_s=42.0,
                     swarm="seq", listen=f"tcp/127.0.0.1:{free_port()}", log_dir=tmp_path,
                     gs_args=["--sequence", str(sequence), "--arena", str(DATA / "arena-e2e.toml"),
                              "--record", str(recording)])
    result = run_swarm(plan, threading.Event())
    assert result.exit_codes["gs"] == 0, (tmp_path / "gs.log").read_text()[-2000:]
    log = load_flight(recording)
    segments = log.segments()
    assert [s.name for s in segments] == ["fig4-3", "triangle", "vertical3"]
    assert [s.version for s in segments] == [0, 1, 2]
    assert [round(s.start_s) for s in segments[1:]] == [14, 28]
    for seg in segments:
        assert within_threshold(seg.final_error), segments
    topics = set(recording_schemas(recording))
    for agent_id in plan.spec.ids:
        for kind in (keys.Kind.AGENT_STATUS, keys.Kind.AGENT_BEARINGS,
                     keys.Kind.SIM_BEARINGS, keys.Kind.SIM_COMMAND,
                     keys.Kind.AGENT_ALIVE):
            assert keys.key("seq", kind, agent_id) in topics
    for kind in (keys.Kind.SIM_MOCAP, keys.Kind.GS_FORMATION, keys.Kind.GS_MOTION,
                 keys.Kind.GS_COMMAND, keys.Kind.GS_HEARTBEAT):
        assert keys.key("seq", kind) in topics
    assert recording_schemas(recording)[keys.sim_mocap("seq")] == ("msgpack", "MocapFrame",
                                                                   "jsonschema")
    assert log.undecodable == 0 and log.metadata["recorder"]["undecodable"] == "0"
    out = tmp_path / "plots"
    plotted = subprocess.run(formation_command("plot", str(recording), "--out", str(out)),
                             cwd=REPO, env=ENV, capture_output=True, text=True, timeout=120)
    assert plotted.returncode == 0, plotted.stderr
    for suffix in ("bearing-error", "velocity", "trajectories"):
        png = out / f"flight-{suffix}.png"
        assert png.stat().st_size > 10_000 and png.read_bytes()[:4] == b"\x89PNG"
    report = subprocess.run(formation_command("report", str(recording), "--json",
                                              str(tmp_path / "r.json")),
                            cwd=REPO, env=ENV, capture_output=True, text=True, timeout=120)
    assert report.returncode == 0, report.stderr
    assert all(name in report.stdout for name in ("fig4-3", "triangle", "vertical3"))
    data = json.loads((tmp_path / "r.json").read_text())
    assert set(data["agents"]) == {"0", "1", "2"}
    assert all(a["solve_ms_p50"] and a["rejected_messages"] == 0
               for a in data["agents"].values())


# ---------------------------------------------------------------------------- 4
@pytest.mark.parametrize("option, text, field", [
    ("--mapping", "[axes.vx]\nindex = 4\nlimit = -1\n", "axes.vx.limit"),
    ("--sequence", "[[formation]]\nfile = \"fig4-3\"\n[[formation]]\nfile = \"triangle\"\n"
                   "t_s = -3.0\n", "formation[1].t_s"),
    ("--arena", "[set_point]\ncentre = [0, 0, 9]\n", "set_point.centre"),
    ("--script", "[[event]]\nt = 1.0\nname = \"launch\"\n", "event[0].name"),
])
def test_bad_file_exits_2_with_one_line_naming_the_field(tmp_path, option, text, field):
    path = tmp_path / "bad.toml"
    path.write_text(text)
    extra = ["--input", "script"] if option == "--script" else []
    done = subprocess.run(formation_command("gs", option, str(path), *extra,
                                            "--zenoh-connect", "tcp/127.0.0.1:9"),
                          cwd=REPO, env=ENV, capture_output=True, text=True, timeout=60)
    assert done.returncode == 2
    lines = done.stderr.strip().splitlines()
    assert len(lines) == 1 and f"field '{field}'" in lines[0] and str(path) in lines[0], lines


def test_swarm_report_measures_the_formation_the_ground_station_flies_now(tmp_path):
    """A sequence switches formations: the report's error follows gs/formation, not the
    first formation (it once printed 19 deg against fig4-4 while square flew at 2 deg)."""
    from formation.metrics import frame_error
    from launcher.report import SwarmObserver
    from protocol import keys as protocol_keys
    from protocol import messages as protocol_messages

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    swarm = "report"
    first, second = (load_formation(resolve_formation(n)) for n in ("fig4-3", "triangle"))
    router = open_session(swarm_router_config([endpoint]))
    sim = spawn(tmp_path, "sim", "sim", "--formation", "fig4-3", "--perturb", "0.3",
                "--swarm", swarm, "--zenoh-connect", endpoint)
    gs_bus = observer_bus = None
    frames: list[protocol_messages.MocapFrame] = []
    try:
        gs_bus = open_bus(swarm, "gs", connect=[endpoint])
        observer_bus = open_bus(swarm, "observer", connect=[endpoint])
        observer = SwarmObserver(observer_bus, first)
        observer_bus.subscribe(protocol_keys.sim_mocap(swarm), protocol_messages.MocapFrame,
                               lambda msg, _key: frames.append(msg))
        station = GroundStation(gs_bus, first)

        def against(spec) -> float:
            frame = frames[-1]
            error = frame_error(frame.ids, frame.positions, frame.yaws, spec.ids, spec.edges,
                                spec.desired_bearings())
            assert error is not None
            return error

        def settled_error() -> float:
            """The observer's latest error, once the (unarmed) vehicles lie on the ground."""
            wait_for(lambda: frames and observer.latest_error() is not None, 60.0)  # sim up
            time.sleep(2.5)
            observed = observer.latest_error()
            assert observed is not None and frames, "no mocap frame reached the observer"
            return observed

        # the mocap is noisy (sub-millimetre): the observer's frame and the test's last one
        # agree to ~1e-3 in error, the two formations differ by far more
        station.publish_formation()
        observed = settled_error()
        assert abs(observed - against(first)) < 0.01, (observed, against(first))
        assert abs(against(second) - against(first)) > 0.05, (against(first), against(second))
        station.set_formation(second)
        observed = settled_error()
        assert observer.target.name == "triangle"
        assert abs(observed - against(second)) < 0.01, (observed, against(second))
    finally:
        for bus in (gs_bus, observer_bus):
            if bus is not None:
                bus.close()
        stop_all([sim])
        router.close()

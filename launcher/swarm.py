"""`formation swarm`: a whole simulated swarm on one machine, each piece its own process.

The launcher holds the rendezvous (a Zenoh router on --zenoh-listen, printed at start) and an
observer session that records the report; it starts `formation sim`, one `formation agent`
per vehicle and `formation gs` as child processes, and stops them all cleanly at the end of
the duration, on Ctrl-C or on SIGTERM.

Stopping is two stages, each with its own grace (SIGTERM, then SIGKILL after it): first the
ground station and the agents (a mavsdk agent lands and disarms its vehicle before it exits,
so its grace covers a landing), then the simulator, which flies those landings and so must
outlive them, and writes its stats.
"""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING

from formation.cache import new_run_dir
from formation.spec import FormationSpec
from launcher.report import SwarmObserver, SwarmReport, build_report
from simulator.stats import SimStats

if TYPE_CHECKING:
    import zenoh

    from transport.bus import Bus

GS_GRACE_S = 4.0
AGENT_GRACE_S = {"zenoh": 4.0, "mavsdk": 35.0}
"""SIGTERM -> exit of an agent. mavsdk: it lands first (PX4 descends at MPC_LAND_SPEED, 0.7 m/s;
MavsdkConfig.land_timeout_s 30 s covers 20 m), then disarms (disarm_timeout_s 3 s)."""
SIM_GRACE_S = 4.0
KILL_WAIT_S = 2.0


@dataclass
class SwarmPlan:
    spec_path: Path
    spec: FormationSpec
    duration_s: float
    controller: str = "mpc"
    vehicle: str = "zenoh"
    swarm: str = "default"
    listen: str = "tcp/127.0.0.1:7447"
    seed: int = 0
    perturb_m: float = 0.5
    perturb_yaw_deg: float = 20.0
    random_start: bool = False
    lift_m: float = 0.0
    """Metres added to every start altitude (the vehicles take off that much higher)."""
    sim_args: list[str] = field(default_factory=list)
    agent_args: list[str] = field(default_factory=list)
    gs_args: list[str] = field(default_factory=list)
    log_dir: Path | None = None
    mavlink_base_port: int = 14540
    secure_dir: Path | None = None
    """TLS + mutual auth + ACL: a secure router on `listen`'s port, one certificate per
    process (generated into the directory if it has none)."""
    view_args: list[str] | None = None
    """`formation view` with these arguments alongside the swarm (None: no viewer)."""
    zenoh_mode: str = "peer"
    """How the processes join the rendezvous: 'peer' (they mesh directly, the default) or
    'client' (one link each, to the launcher's router, which routes every sample)."""
    piloted: bool = False
    """The ground station runs in the foreground (the pilot's terminal: its input and
    monitor); the flight ends when it exits, when every agent has landed after flying, or
    at the duration."""
    realtime_priority: int = 0
    """SCHED_FIFO once every agent flies (0: the normal scheduler; the start-up, every
    process at once, stays on it): the launcher, the agents (with their MAVSDK servers) and
    the ground station at this priority, the simulator one above (the simulated world must
    not be starved by the vehicles' controllers); realtime_priority_problem says first
    whether they can have it."""


def takeoff_heights(plan: SwarmPlan) -> list[float]:
    """Each vehicle takes off to the height of its (perturbed) start, as `formation sim` draws
    it; the simulator's MAVLink vehicles start landed below it."""
    from simulator.starts import initial_poses

    positions, _ = initial_poses(plan.spec, plan.seed, plan.perturb_m, plan.perturb_yaw_deg,
                                 plan.random_start, plan.lift_m)
    return [float(max(z, 0.8)) for z in positions[:, 2]]


def formation_command(*args: str) -> list[str]:
    return [sys.executable, "-m", "launcher", *args]


class Swarm:
    """Child processes of one swarm; `stop()` is idempotent and leaves no orphan."""

    def __init__(self, plan: SwarmPlan) -> None:
        self.plan = plan
        self.children: dict[str, subprocess.Popen] = {}
        self.log_dir = plan.log_dir or new_run_dir("swarm")
        self.log_dir.mkdir(parents=True, exist_ok=True)
        self.stats_path = self.log_dir / "sim-stats.json"

    def _spawn(self, name: str, args: list[str]) -> subprocess.Popen:
        """A child in its own session (the launcher stops its process group). The piloted
        ground station keeps the launcher's terminal as stdin and stdout (the pilot's keys,
        the monitor); its stderr still goes to its log."""
        foreground = self.plan.piloted and name == "gs"
        log = open(self.log_dir / f"{name.replace('/', '-')}.log", "w")  # noqa: SIM115
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        args = [*args, *self._secure_args(name)]
        child = subprocess.Popen(formation_command(*args), stdout=None if foreground else log,
                                 stderr=log if foreground else subprocess.STDOUT,
                                 env=env, start_new_session=True)
        self.children[name] = child
        return child

    def common(self) -> list[str]:
        if self.plan.zenoh_mode == "client" and self.plan.secure_dir is None:
            return ["--swarm", self.plan.swarm, "--zenoh-config", str(self._client_config())]
        return ["--swarm", self.plan.swarm, "--zenoh-connect", self.plan.listen]

    def _client_config(self) -> Path:
        """zenoh_mode 'client': one Zenoh client configuration for every child (a secure
        swarm's children are clients already, with their own certificates)."""
        from transport.zenoh_config import client_settings

        path = self.log_dir / "zenoh-client.json5"
        if not path.exists():
            path.write_text(json.dumps(client_settings([self.plan.listen]), indent=1))
        return path

    def _secure_args(self, name: str) -> list[str]:
        """--secure: this process's TLS client config (its own certificate) and directory."""
        if self.plan.secure_dir is None:
            return []
        from launcher.deploy_config import secure_settings

        if name.startswith("agent-"):
            role, agent_id = "agent", int(name.split("-", 1)[1])
        else:
            role, agent_id = {"sim": "simulator", "gs": "groundstation",
                              "view": "groundstation"}[name], None
        path = self.log_dir / f"zenoh-{name}.json5"
        path.write_text(json.dumps(secure_settings(role, agent_id, self.plan.secure_dir,
                                                   port=listen_port(self.plan.listen)),
                                   indent=1))
        return ["--zenoh-config", str(path), "--security-dir", str(self.plan.secure_dir)]

    def start(self) -> None:
        p = self.plan
        self._spawn("sim", ["sim", "--formation", str(p.spec_path), *self.common(),
                            "--seed", str(p.seed), "--perturb", str(p.perturb_m),
                            "--perturb-yaw-deg", str(p.perturb_yaw_deg),
                            "--stats-out", str(self.stats_path),
                            *(["--random-start"] if p.random_start else []),
                            "--lift", str(p.lift_m),
                            *self.vehicle_link_args(), *p.sim_args])
        for agent_id in p.spec.ids:
            self.start_agent(agent_id)
        self._spawn("gs", ["gs", "--formation", str(p.spec_path), *self.common(),
                           "--start-when-alive", str(p.spec.n), *p.gs_args])
        if p.view_args is not None:
            self._spawn("view", ["view", *self.common(), *p.view_args])
        self.write_pids()

    def use_realtime_priority(self) -> None:
        """The plan's SCHED_FIFO for the launcher and the running simulator (one above),
        agents and ground station (not the viewer: it serves people, not vehicles); a child
        started later (a rejoining agent) stays on the normal scheduler."""
        priority = self.plan.realtime_priority
        if priority == 0:
            return
        from transport.lifecycle import use_realtime_priority

        use_realtime_priority(priority, reset_on_fork=True, children=False)
        for name, child in self.children.items():
            if child.poll() is None and name != "view":
                above = 1 if name == "sim" else 0
                use_realtime_priority(priority + above, pid=child.pid)

    def write_pids(self) -> None:
        """log_dir/pids.json: child name -> pid (for tests and operators)."""
        (self.log_dir / "pids.json").write_text(
            json.dumps({name: child.pid for name, child in self.children.items()}))

    def vehicle_link_args(self) -> list[str]:
        if self.plan.vehicle != "mavsdk":
            return []
        base = self.plan.mavlink_base_port
        return ["--mavlink", "--mavlink-base-port", str(base),
                "--mavlink-local-base-port", str(base + 40)]

    def agent_vehicle_args(self, agent_id: int) -> list[str]:
        if self.plan.vehicle != "mavsdk":
            return ["--vehicle", "zenoh"]
        index = self.plan.spec.ids.index(agent_id)
        height = takeoff_heights(self.plan)[index]
        return ["--vehicle", "mavsdk", "--mavsdk-url",
                f"udpin://127.0.0.1:{self.plan.mavlink_base_port + index}",
                "--takeoff-height", f"{height:.3f}"]

    def start_agent(self, agent_id: int) -> subprocess.Popen:
        p = self.plan
        return self._spawn(f"agent-{agent_id}", [
            "agent", "--id", str(agent_id), "--controller", p.controller,
            *self.agent_vehicle_args(agent_id), *self.common(), *p.agent_args])

    def alive(self) -> dict[str, bool]:
        return {name: child.poll() is None for name, child in self.children.items()}

    def stop(self, names: list[str] | None = None) -> dict[str, int | None]:
        """Stop these children (default all) in two stages, each with its own grace: the ground
        station and the agents, then the simulator. Idempotent; returns the exit codes."""
        names = list(self.children) if names is None else names
        self._stop_stage({n: self.grace_s(n) for n in names if n != "sim"})
        self._stop_stage({n: self.grace_s(n) for n in names if n == "sim"})
        return {name: self.children[name].returncode for name in names}

    def grace_s(self, name: str) -> float:
        if name.startswith("agent-"):
            return AGENT_GRACE_S[self.plan.vehicle]
        return SIM_GRACE_S if name == "sim" else GS_GRACE_S

    def _stop_stage(self, graces: dict[str, float]) -> None:
        """SIGTERM every one at once; SIGKILL each one still running after its own grace."""
        started = time.monotonic()
        for name in graces:
            self._signal(name, signal.SIGTERM)
        for name, grace in sorted(graces.items(), key=lambda item: item[1]):
            child = self.children[name]
            try:
                child.wait(max(started + grace - time.monotonic(), 0.05))
            except subprocess.TimeoutExpired:
                self._signal(name, signal.SIGKILL)
                try:
                    child.wait(KILL_WAIT_S)
                except subprocess.TimeoutExpired:  # unkillable (D state): report it as None
                    pass

    def _signal(self, name: str, signum: int) -> None:
        child = self.children[name]
        if child.poll() is None:
            try:
                os.killpg(child.pid, signum)
            except ProcessLookupError:
                pass


SWARM_REALTIME_PRIORITY_HELP = (
    "SCHED_FIFO for the swarm's processes once every agent flies (the start-up stays on the "
    "normal scheduler): the launcher, the agents and the ground station at this priority "
    "(1-98), the simulator one above; 0 (the default): the normal scheduler. Needs "
    "root or CAP_SYS_NICE; docs/runtime.md, seventh pass.")


def realtime_priority_problem(priority: int) -> str | None:
    """Why a swarm's children cannot run at this --realtime-priority (None: they can)."""
    if priority == 0:
        return None
    if not 1 <= priority <= 98:
        return (f"--realtime-priority {priority}: expected 0 (off) or 1-98 (the simulator "
                "runs one above)")
    from transport.lifecycle import can_use_realtime_priority

    problem = can_use_realtime_priority(priority + 1)
    if problem is None:
        return None
    reason = str(problem).split(": ", 1)[-1]
    return f"--realtime-priority {priority} (the simulator at {priority + 1}): {reason}"


def listen_port(endpoint: str) -> int:
    """The port of an endpoint such as tcp/127.0.0.1:7447."""
    return int(endpoint.rsplit(":", 1)[1])


def prepare_secure_dir(secure_dir: Path, agent_ids: list[int]) -> None:
    """Test certificates into an empty directory; a clear error if some are missing."""
    from launcher.deploy_config import count_agent_certificates, make_test_certificates

    needed = max(agent_ids) + 1
    if not (secure_dir / "ca.pem").exists():
        secure_dir.mkdir(parents=True, exist_ok=True)
        make_test_certificates(secure_dir, needed)
    if count_agent_certificates(secure_dir) < needed:
        raise RuntimeError(f"{secure_dir} has certificates for agents 0.."
                           f"{count_agent_certificates(secure_dir) - 1}, the swarm needs "
                           f"0..{needed - 1} (deploy/security/make-certs.sh DIR {needed})")


def pilot_done(swarm: Swarm, observer: SwarmObserver) -> bool:
    """A piloted flight ends when the ground station exits (the pilot quit) or when every
    agent reports `landed` (the pilot landed the swarm)."""
    modes = [observer.modes.get(agent_id) for agent_id in swarm.plan.spec.ids]
    return not swarm.alive().get("gs", True) or all(mode == "landed" for mode in modes)


def open_rendezvous(plan: SwarmPlan) -> tuple[zenoh.Session, Callable[[], Bus]]:
    """The launcher's router and observer sessions (secure: a TLS router with the ACL, the
    observer a TLS client with the ground station's certificate, reading only)."""
    from transport.bus import Bus
    from transport.session import open_bus, swarm_router_config
    from transport.zenoh_config import open_session

    if plan.secure_dir is None:
        router = open_session(swarm_router_config([plan.listen]))
        if plan.zenoh_mode == "client":
            from transport.zenoh_config import client_settings, config_from_settings

            return router, lambda: Bus(open_session(config_from_settings(client_settings(
                [plan.listen]))), plan.swarm, "observer")
        return router, lambda: open_bus(plan.swarm, "observer", connect=[plan.listen])
    from launcher.deploy_config import secure_config

    prepare_secure_dir(plan.secure_dir, list(plan.spec.ids))
    port = listen_port(plan.listen)
    router = open_session(secure_config("router", None, plan.secure_dir, port=port,
                                        n_agents=max(plan.spec.ids) + 1))
    return router, lambda: Bus(open_session(secure_config(
        "groundstation", None, plan.secure_dir, port=port)), plan.swarm, "observer")


def prebuild_solver(plan: SwarmPlan) -> None:
    """Compile (or load) the NMPC once here, so the agents start from the on-disk cache
    instead of all compiling the same code at once."""
    if plan.controller == "mpc":
        from agent.nmpc import BearingNmpc, NmpcConfig

        BearingNmpc(NmpcConfig())


def run_swarm(plan: SwarmPlan, stop: threading.Event,
              on_progress: Callable[[float, SwarmObserver], None] | None = None,
              after_flight: Callable[[SwarmObserver], None] | None = None
              ) -> SwarmReport:
    """Run the swarm for plan.duration_s (or until stop); return the report.
    after_flight(observer), if given, runs once the flight is over (the report's window has
    ended) and before the swarm is stopped (the benchmark's emergency stop)."""
    prebuild_solver(plan)
    router, observer_bus = open_rendezvous(plan)
    swarm = Swarm(plan)
    observer = None
    t0 = 0.0
    try:
        observer = SwarmObserver(observer_bus(), plan.spec)
        swarm.start()
        observer.wait_for_start(stop, timeout_s=120.0, expected=plan.spec.n)
        swarm.use_realtime_priority()
        t0 = time.monotonic()
        while not stop.is_set() and time.monotonic() - t0 < plan.duration_s:
            if on_progress:
                on_progress(time.monotonic() - t0, observer)
            if plan.piloted and pilot_done(swarm, observer):
                break
            stop.wait(0.2)
        observer.end_s = time.time()
        if after_flight is not None and not stop.is_set():
            after_flight(observer)
    finally:
        if observer is not None and observer.end_s is None:
            observer.end_s = time.time()
        codes = swarm.stop()
        if observer is not None:
            observer.bus.close()
        router.close()
    sim = SimStats.from_json(swarm.stats_path.read_text()) if swarm.stats_path.exists() \
        else None
    if math.isinf(plan.duration_s):  # a piloted flight without --duration: what was flown
        plan = replace(plan, duration_s=round(time.monotonic() - t0, 1) if t0 else 0.0)
    return build_report(observer, plan, sim, codes, str(swarm.log_dir))

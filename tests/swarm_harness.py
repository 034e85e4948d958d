"""Helpers to start and observe swarms (or single processes) in tests.

    with TestSwarm(tmp_path, n_agents=3) as swarm:      # router + sim + agents + gs
        swarm.start()
        obs = swarm.observer()                           # a session in the test process
        obs.wait_flying(3)
        swarm.kill("agent-1"); swarm.restart("agent-1")
        obs.error_deg(window_s=2.0)

Every child runs in its own process group with its log in the test's directory; `close()`
(and the context manager) SIGKILLs whatever is left, so no test leaves processes behind.
`python -m tests.swarm_harness flood ...` is the hostile publisher of the flood tests.
"""

from __future__ import annotations

import json
import os
import random
import signal
import subprocess
import sys
import time
from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from formation.metrics import error_to_angle_deg
from formation.spec import load_formation, resolve_formation
from formation.vehicle import VehicleParams
from launcher.report import SwarmObserver
from launcher.swarm import Swarm, SwarmPlan
from protocol import keys
from protocol import messages as m
from transport.bus import Bus
from transport.zenoh_config import (
    client_settings,
    config_from_settings,
    open_session,
    peer_settings,
    router_settings,
)

REPO = Path(__file__).resolve().parent.parent
PYTHON = sys.executable
ROUTER_CODE = r"""
import json, sys, zenoh
from transport.zenoh_config import serve_router
serve_router(zenoh.Config.from_json5(sys.argv[1]))
"""
FIG4 = {3: "fig4-3", 4: "fig4-4", 5: "fig4-5"}


def killpg(proc: subprocess.Popen, sig: int = signal.SIGKILL) -> None:
    if proc.poll() is None:
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            pass


def wait_for(predicate, timeout_s: float, step_s: float = 0.05) -> bool:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(step_s)
    return bool(predicate())


class Procs:
    """Named child processes, each in its own session/process group, logs in log_dir."""

    def __init__(self, log_dir: Path) -> None:
        self.log_dir = log_dir
        log_dir.mkdir(parents=True, exist_ok=True)
        self.children: dict[str, subprocess.Popen] = {}

    def spawn(self, name: str, cmd: list[str], netns: str | None = None,
              env: dict[str, str] | None = None) -> subprocess.Popen:
        if netns:
            cmd = ["ip", "netns", "exec", netns, *cmd]
        log = open(self.log_path(name), "a")  # noqa: SIM115 - owned by the child
        full_env = dict(os.environ, PYTHONUNBUFFERED="1", **(env or {}))
        child = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, cwd=REPO,
                                 env=full_env, start_new_session=True)
        log.close()
        self.children[name] = child
        return child

    def log_path(self, name: str) -> Path:
        return self.log_dir / f"{name.replace('/', '-')}.log"

    def log(self, name: str) -> str:
        path = self.log_path(name)
        return path.read_text(errors="replace") if path.exists() else ""

    def router(self, name: str, settings: dict[str, Any], netns: str | None = None,
               timeout_s: float = 20.0) -> subprocess.Popen:
        """A router process from zenoh settings; returns once it listens."""
        start = len(self.log(name))
        child = self.spawn(name, [PYTHON, "-c", ROUTER_CODE, json.dumps(settings)], netns)
        if not wait_for(lambda: "router listening" in self.log(name)[start:]
                        or child.poll() is not None, timeout_s):
            raise AssertionError(f"router {name} did not start: {self.log(name)[-2000:]}")
        if child.poll() is not None:
            raise AssertionError(f"router {name} exited: {self.log(name)[-2000:]}")
        return child

    def kill(self, name: str, sig: int = signal.SIGKILL, timeout_s: float = 10.0) -> None:
        child = self.children[name]
        killpg(child, sig)
        try:
            child.wait(timeout_s)
        except subprocess.TimeoutExpired:
            killpg(child, signal.SIGKILL)
            child.wait(5.0)

    def alive(self, name: str) -> bool:
        return self.children[name].poll() is None

    def close(self) -> None:
        for child in self.children.values():
            killpg(child, signal.SIGKILL)
        for child in self.children.values():
            try:
                child.wait(5.0)
            except subprocess.TimeoutExpired:
                pass


class _HarnessSwarm(Swarm):
    """launcher.swarm.Swarm with per-process network namespaces, Zenoh configs and env."""

    def __init__(self, plan: SwarmPlan, procs: Procs, netns: dict[str, str],
                 configs: dict[str, Path], extra: dict[str, list[str]]) -> None:
        super().__init__(plan)
        self.procs, self.netns, self.configs, self.extra = procs, netns, configs, extra
        self.args: dict[str, list[str]] = {}
        self.children = procs.children

    def _spawn(self, name: str, args: list[str]) -> subprocess.Popen:
        self.args[name] = args
        role = "agent" if name.startswith("agent-") else name
        full = [*args, *self.extra.get(name, []),
                *(self.extra.get(role, []) if role != name else [])]
        if name in self.configs:
            full += ["--zenoh-config", str(self.configs[name])]
        return self.procs.spawn(name, [PYTHON, "-m", "launcher", *full], self.netns.get(name))

    def respawn(self, name: str) -> subprocess.Popen:
        return self._spawn(name, self.args[name])


class TestSwarm:
    """Router + `formation sim` + agents + `formation gs` as separate processes."""

    __test__ = False  # not a pytest class

    def __init__(self, tmp: Path, n_agents: int = 3, *, controller: str = "mpc",
                 vehicle: str = "zenoh", swarm: str = "t", router_port: int,
                 mode: str = "peer", router_extra: dict[str, Any] | None = None,
                 netns: dict[str, str] | None = None, configs: dict[str, Path] | None = None,
                 extra: dict[str, list[str]] | None = None, mavlink_base_port: int = 14540,
                 router_listen: list[str] | None = None, seed: int = 0) -> None:
        self.tmp = tmp
        self.procs = Procs(tmp / "logs")
        self.mode = mode
        self.router_port = router_port
        self.endpoint = f"tcp/127.0.0.1:{router_port}"
        self.router_listen = router_listen or [self.endpoint]
        self.router_extra = router_extra or {}
        path = resolve_formation(FIG4[n_agents])
        self.spec = load_formation(path)
        self.plan = SwarmPlan(spec_path=path, spec=self.spec, duration_s=0.0,
                              controller=controller, vehicle=vehicle, swarm=swarm,
                              listen=self.endpoint, seed=seed, log_dir=self.procs.log_dir,
                              mavlink_base_port=mavlink_base_port)
        self.swarm = _HarnessSwarm(self.plan, self.procs, netns or {}, configs or {},
                                   extra or {})
        self._observers: list[Observer] = []

    # -- processes ---------------------------------------------------------------------------
    def router_settings(self) -> dict[str, Any]:
        settings = router_settings(self.router_listen)
        if self.mode == "peer":
            settings["scouting"]["gossip"] = {"enabled": True}
        for path, value in self.router_extra.items():
            node = settings
            *parents, leaf = path.split("/")
            for part in parents:
                node = node.setdefault(part, {})
            node[leaf] = value
        return settings

    def start_router(self) -> None:
        self.procs.router("router", self.router_settings())

    def start(self, router: bool = True) -> None:
        if router:
            self.start_router()
        self.swarm.start()

    def kill(self, name: str, sig: int = signal.SIGKILL) -> None:
        self.procs.kill(name, sig)

    def restart(self, name: str) -> None:
        if name == "router":
            self.start_router()
        else:
            self.swarm.respawn(name)

    def observer(self, connect: list[str] | None = None) -> Observer:
        """A session in the test process (client of the router in client mode)."""
        endpoints = connect or [self.endpoint]
        if self.mode == "peer":
            settings = peer_settings(["tcp/127.0.0.1:0"], endpoints)
            settings["scouting"]["gossip"] = {"enabled": True}
        else:
            settings = client_settings(endpoints)
        bus = Bus(open_session(config_from_settings(settings)), self.plan.swarm, "observer")
        obs = Observer(bus, self.spec)
        self._observers.append(obs)
        return obs

    def sim_stats(self) -> dict:
        path = self.swarm.stats_path
        return json.loads(path.read_text()) if path.exists() else {}

    def stop(self) -> dict[str, int | None]:
        """Graceful stop as `formation swarm` does it (launcher.swarm.Swarm.stop): SIGTERM the
        agents and the gs, then the simulator, each with its own grace; then SIGKILL."""
        return self.swarm.stop([n for n in self.procs.children if n != "router"])

    def close(self) -> None:
        for obs in self._observers:
            obs.close()
        self.procs.close()

    def __enter__(self) -> TestSwarm:
        return self

    def __exit__(self, *_exc: object) -> None:
        self.close()


class Observer(SwarmObserver):
    """SwarmObserver plus per-agent status history and a check of every vehicle command."""

    def __init__(self, bus: Bus, spec, params: VehicleParams | None = None) -> None:
        super().__init__(bus, spec)
        self.params = params or VehicleParams()
        self.history: dict[int, list[tuple[float, m.AgentStatus]]] = defaultdict(list)
        self.commands: dict[int, list[tuple[float, float, np.ndarray]]] = defaultdict(list)
        self.bad_commands: list[str] = []
        self.latencies: list[tuple[float, float]] = []
        """(receive time, bearing stamp -> command received here, s) per command."""
        self.positions: list[tuple[float, np.ndarray]] = []
        swarm = bus.swarm
        bus.subscribe(keys.expr(swarm, keys.Kind.SIM_COMMAND), m.VehicleCommand, self._command)
        self.start_s = time.time()
        self._closed = False

    def _status(self, msg: m.AgentStatus, key: str) -> None:
        super()._status(msg, key)
        with self._lock:
            self.history[msg.agent_id].append((time.time(), msg))

    def _mocap(self, msg: m.MocapFrame, key: str) -> None:
        super()._mocap(msg, key)
        ids = list(msg.ids)
        if set(self.spec.ids) <= set(ids):
            index = [ids.index(i) for i in self.spec.ids]
            with self._lock:
                self.positions.append((time.time(), np.asarray(msg.positions)[index].copy()))

    def positions_between(self, t0: float, t1: float) -> np.ndarray:
        with self._lock:
            return np.array([p for t, p in self.positions if t0 <= t <= t1])

    def latency_ms(self, t0: float, t1: float, q: float = 50.0) -> float:
        with self._lock:
            values = [v for t, v in self.latencies if t0 <= t <= t1]
        return float(np.percentile(values, q) * 1e3) if values else float("nan")

    def _command(self, msg: m.VehicleCommand, key: str) -> None:
        """Invariant: every vehicle command is finite and inside the vehicle's bounds."""
        p = self.params
        rates = np.asarray(msg.rates_body, float)
        limits = np.array([p.rates_xy_max_rad_s, p.rates_xy_max_rad_s, p.rate_z_max_rad_s])
        ok = (np.isfinite(msg.thrust_n) and np.all(np.isfinite(rates))
              and p.thrust_min_n - 1e-9 <= msg.thrust_n <= p.thrust_max_n + 1e-9
              and np.all(np.abs(rates) <= limits + 1e-9))
        with self._lock:
            now = time.time()
            self.commands[msg.agent_id].append((now, float(msg.thrust_n), rates))
            if msg.source_bearing_stamp_s > 0:
                self.latencies.append((now, now - msg.source_bearing_stamp_s))
            if not ok:
                self.bad_commands.append(f"{key}: thrust {msg.thrust_n} rates {rates}")

    # -- queries -----------------------------------------------------------------------------
    def wait_flying(self, n: int, timeout_s: float = 90.0) -> bool:
        ok = wait_for(lambda: len(self.alive) >= n and sum(
            mode == "flying" for mode in self.modes.values()) >= n, timeout_s)
        self.start_s = time.time()
        return ok

    def wait_modes(self, wanted: set[str], ids, timeout_s: float) -> bool:
        return wait_for(lambda: all(self.modes.get(i) in wanted for i in ids), timeout_s)

    def errors_since(self, t0: float, t1: float | None = None) -> np.ndarray:
        with self._lock:
            return np.array([e for t, e in self.errors if t >= t0 and (t1 is None or t <= t1)])

    def error_deg(self, window_s: float = 1.0) -> float:
        """Mean bearing error over the last window_s, as an angle (deg)."""
        errors = self.errors_since(time.time() - window_s)
        return float(error_to_angle_deg(float(np.mean(errors)))) if len(errors) else math_nan()

    def last_status(self, agent_id: int) -> m.AgentStatus:
        """The agent's newest status; AssertionError if it has sent none yet."""
        with self._lock:
            status = self.statuses.get(agent_id)
        assert status is not None, f"no status from agent {agent_id} yet"
        return status

    def modes_since(self, agent_id: int, t0: float) -> list[str]:
        with self._lock:
            return [s.mode for t, s in self.history[agent_id] if t >= t0]

    def command_gaps(self, agent_id: int, t0: float, t1: float) -> float:
        """Longest gap between commands to agent_id's vehicle in [t0, t1] (s)."""
        with self._lock:
            stamps = [t for t, _, _ in self.commands[agent_id] if t0 <= t <= t1]
        if len(stamps) < 2:
            return float("inf")
        return float(np.max(np.diff([t0, *stamps, t1])))

    def close(self) -> None:
        if not self._closed:
            self._closed = True
            self.bus.close()


def math_nan() -> float:
    return float("nan")


# --- the hostile flood -------------------------------------------------------------------------

def flood_keys(swarm: str, ids: list[int]) -> list[str]:
    """Every key a process of the swarm subscribes to."""
    out = [keys.gs_formation(swarm), keys.gs_motion(swarm), keys.gs_command(swarm),
           keys.gs_heartbeat(swarm), keys.sim_mocap(swarm)]
    for i in ids:
        out += [keys.agent_bearings(swarm, i),
                keys.sim_bearings(swarm, i), keys.sim_command(swarm, i)]
    return out


def agent_flood_keys(swarm: str, agent_id: int, ids: Sequence[int]) -> list[str]:
    """The flooded keys agent `agent_id` (zenoh vehicle backend) subscribes to."""
    out = [keys.gs_formation(swarm), keys.gs_motion(swarm), keys.gs_command(swarm),
           keys.gs_heartbeat(swarm), keys.sim_bearings(swarm, agent_id)]
    return out + [keys.agent_bearings(swarm, i) for i in ids if i != agent_id]


def _samples() -> dict[type, dict]:
    """One valid wire map per message type (from the protocol tests' samples)."""
    import msgpack

    from protocol.codec import encode
    from tests.test_protocol import SAMPLES

    return {type(s): msgpack.unpackb(encode(s), raw=False) for s in SAMPLES}


def hostile_payload(key: str, swarm: str, rng: random.Random, samples: dict[type, dict],
                    captured: dict[str, list[bytes]]) -> tuple[str, bytes]:
    """(kind of attack, payload) for one key: garbage, wrong type, NaN, non-unit, version,
    replay. Every one of them must be rejected by the receiver."""
    import msgpack

    kind, _ = keys.parse_key(key, swarm)
    schema = keys.schema_for(kind)
    assert schema is not None, f"{key} carries no message"
    attack = rng.choice(["bytes", "type", "nan", "unit", "version", "replay"])
    if attack == "replay" and captured.get(key):
        return attack, rng.choice(captured[key])
    if attack == "bytes" or attack == "replay":
        return "bytes", bytes(rng.getrandbits(8) for _ in range(rng.randint(0, 300)))
    if attack == "type":
        other = rng.choice([t for t in samples if t is not schema])
        return attack, msgpack.packb(samples[other], use_bin_type=True)
    raw = json_copy(samples[schema])
    if attack == "version":
        from protocol.messages import SCHEMA_VERSION

        raw["v"] = rng.choice([SCHEMA_VERSION - 1, SCHEMA_VERSION + 1, 99, -1])
        return attack, msgpack.packb(raw, use_bin_type=True)
    arrays = [k for k, v in raw.items() if isinstance(v, dict) and v.get("data")]
    if attack == "unit":
        unit_fields = [k for k in ("bearings", "quaternion", "desired_bearings") if k in arrays]
        if unit_fields:
            name = rng.choice(unit_fields)
            arr = np.frombuffer(raw[name]["data"], "<f8").copy() * rng.choice([0.5, 1.1, 7.0])
            raw[name]["data"] = arr.tobytes()
            return attack, msgpack.packb(raw, use_bin_type=True)
    # NaN / inf in an array element or a float scalar (the header's stamp if nothing else)
    bad = rng.choice([float("nan"), float("inf"), -float("inf")])
    if arrays and rng.random() < 0.5:
        name = rng.choice(arrays)
        arr = np.frombuffer(raw[name]["data"], "<f8").copy()
        arr[rng.randrange(arr.size)] = bad
        raw[name]["data"] = arr.tobytes()
    else:
        floats = [k for k, v in raw.items() if isinstance(v, float)]
        raw[rng.choice(floats)] = bad
    return "nan", msgpack.packb(raw, use_bin_type=True)


def json_copy(raw: dict) -> dict:
    return {k: (dict(v) if isinstance(v, dict) else v) for k, v in raw.items()}


def flood(endpoint: str, swarm: str, ids: list[int], count: int, rate_hz: float,
          seed: int, out: Path, mode: str = "peer") -> None:
    """Publish `count` hostile messages spread over the flooded keys; write the counts.

    The payloads are made before joining and the replays are captured in a 1 s window
    before the flood (with nice 10): an attacker's CPU is not the swarm's, even on one host.
    """
    import zenoh

    os.nice(10)
    rng = random.Random(seed)
    samples = _samples()
    all_keys = flood_keys(swarm, ids)
    plan = [(all_keys[i % len(all_keys)], *hostile_payload(all_keys[i % len(all_keys)], swarm,
                                                             rng, samples, {}))
            for i in range(count)]
    if mode == "client":
        settings = client_settings([endpoint])
    else:  # like every process of a `formation swarm`: a peer meshing through gossip
        settings = peer_settings(["tcp/127.0.0.1:0"], [endpoint])
        settings["scouting"]["gossip"] = {"enabled": True}
    session = open_session(config_from_settings(settings))
    captured: dict[str, list[bytes]] = defaultdict(list)

    def capture(sample: zenoh.Sample) -> None:
        bucket = captured[str(sample.key_expr)]
        if len(bucket) < 20:
            bucket.append(sample.payload.to_bytes())

    subs = [session.declare_subscriber(k, capture) for k in all_keys]
    time.sleep(1.0)
    for sub in subs:
        sub.undeclare()
    publishers = {k: session.declare_publisher(k, congestion_control=zenoh.CongestionControl.BLOCK)
                  for k in all_keys}
    sent: dict[str, int] = defaultdict(int)
    attacks: dict[str, int] = defaultdict(int)
    period = 1.0 / rate_hz
    next_t = time.monotonic()
    for key, attack, payload in plan:
        if rng.random() < 1 / 6 and captured.get(key):  # a replay instead
            attack, payload = "replay", rng.choice(captured[key])
        publishers[key].put(payload)
        sent[key] += 1
        attacks[attack] += 1
        next_t += period
        delay = next_t - time.monotonic()
        if delay > 0:
            time.sleep(delay)
    time.sleep(0.5)
    out.write_text(json.dumps({"sent": sent, "attacks": attacks, "total": count}))
    for publisher in publishers.values():
        publisher.undeclare()
    session.close()


def main(argv: list[str]) -> None:
    if argv[0] == "flood":
        endpoint, swarm, ids, count, rate, seed, out, mode = argv[1:9]
        flood(endpoint, swarm, [int(i) for i in ids.split(",")], int(count), float(rate),
              int(seed), Path(out), mode)
    else:
        raise SystemExit(f"unknown harness command {argv[0]!r}")


if __name__ == "__main__":
    main(sys.argv[1:])

"""`formation doctor`: pre-flight checks on a vehicle or the ground station, as a table.

Zenoh (the session opens, a router or peer is reached, who is alive), the clock offset to the
ground station (gs/heartbeat stamps against local receipt, less half a measured round trip),
bearings arriving at the expected rate, the MAVSDK link (autopilot, armed, mode, the PX4
parameters of deploy/px4-params.md) and the NMPC (builds; solve time against the 20 ms
period). Every wait is bounded by --timeout: an unreachable peer fails, it never hangs.
Exit status 1 when a check fails (WARN does not fail), 2 on a bad configuration.
"""

from __future__ import annotations

import json
import os
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any, TypeVar

import numpy as np
import typer
import zenoh
from rich.console import Console
from rich.table import Table

from formation.errors import ConfigError
from protocol import keys
from protocol import messages as m
from transport.bus import Bus
from transport.session import DEFAULT_SWARM, runtime_config
from transport.zenoh_config import open_session

T = TypeVar("T")
PASS, WARN, FAIL, SKIP = "PASS", "WARN", "FAIL", "SKIP"
CONTROL_PERIOD_MS = 20.0


@dataclass(frozen=True)
class Check:
    name: str
    status: str
    detail: str


@dataclass(frozen=True)
class ParamRule:
    name: str
    kind: str  # "float" | "int"
    ok: Callable[[float], bool]
    expect: str
    required: bool
    """Unreadable or out of range: FAIL if required, else WARN."""


PARAMS = (
    ParamRule("MPC_THR_HOVER", "float", lambda v: 0.1 <= v <= 0.8, "0.1-0.8", True),
    ParamRule("COM_OF_LOSS_T", "float", lambda v: 0.0 < v <= 1.0, "<= 1.0 s (0.3)", True),
    ParamRule("COM_OBL_RC_ACT", "int", lambda v: int(v) in (4, 5), "4 Land or 5 Hold", False),
    ParamRule("COM_DISARM_LAND", "float", lambda v: 0.0 < v <= 5.0, "0-5 s (2)", False),
    ParamRule("MIS_TAKEOFF_ALT", "float", lambda v: 0.3 <= v <= 5.0, "0.3-5 m (1.5)", False),
    ParamRule("MC_ROLLRATE_MAX", "float", lambda v: v >= 172.0, ">= 172 deg/s (220)", False),
    ParamRule("MC_PITCHRATE_MAX", "float", lambda v: v >= 172.0, ">= 172 deg/s (220)", False),
    ParamRule("MC_YAWRATE_MAX", "float", lambda v: v >= 57.0, ">= 57 deg/s (200)", False),
)


def with_timeout(fn: Callable[[], T], timeout_s: float) -> tuple[bool, T | None, str]:
    """(finished, value, error) of fn() run on a daemon thread for at most timeout_s."""
    box: dict[str, Any] = {}

    def run() -> None:
        try:
            box["value"] = fn()
        except Exception as exc:  # noqa: BLE001 - reported as the check's failure
            box["error"] = str(exc) or type(exc).__name__

    thread = threading.Thread(target=run, daemon=True)
    thread.start()
    thread.join(timeout_s)
    if thread.is_alive():
        return False, None, f"no answer within {timeout_s:.1f} s"
    return "error" not in box, box.get("value"), box.get("error", "")


def wait_for(predicate: Callable[[], bool], timeout_s: float, step_s: float = 0.05) -> bool:
    deadline = time.monotonic() + timeout_s
    while not predicate():
        if time.monotonic() >= deadline:
            return False
        time.sleep(step_s)
    return True


# --- Zenoh --------------------------------------------------------------------------------

def check_zenoh(config: zenoh.Config, endpoints: str, timeout_s: float
                ) -> tuple[list[Check], zenoh.Session | None]:
    done, session, error = with_timeout(lambda: open_session(config), timeout_s)
    if not done or session is None:
        return [Check("zenoh session", FAIL, f"cannot open ({endpoints}): {error}")], None
    checks = [Check("zenoh session", PASS, f"open, zid {session.zid()}")]

    def reached() -> bool:
        return bool(list(session.info.routers_zid()) or list(session.info.peers_zid()))

    if wait_for(reached, timeout_s):
        routers = [str(z) for z in session.info.routers_zid()]
        peers = [str(z) for z in session.info.peers_zid()]
        checks.append(Check("router reachable", PASS,
                            f"{len(routers)} router(s), {len(peers)} peer(s) via {endpoints}"))
    else:
        checks.append(Check("router reachable", FAIL,
                            f"no router or peer on {endpoints} within {timeout_s:.1f} s"))
    return checks, session


def liveliness(session: zenoh.Session, expr: str, timeout_s: float) -> tuple[list[str], float]:
    """Keys of the live tokens matching expr, and the query's round trip (s)."""
    start = time.monotonic()
    found = []
    for reply in session.liveliness().get(expr, timeout=timeout_s):
        if reply.ok is not None:
            found.append(str(reply.ok.key_expr))
    return found, time.monotonic() - start


def check_members(session: zenoh.Session, swarm: str, expect_agents: int, timeout_s: float
                  ) -> tuple[list[Check], float]:
    tokens, rtt = liveliness(session, f"{keys.ROOT}/{swarm}/**", min(timeout_s, 2.0))
    agents = sorted(int(k.split("/")[3]) for k in tokens
                    if k.endswith("/alive") and "/agent/" in k)
    checks = [
        Check("gs alive", PASS if keys.gs_alive(swarm) in tokens else FAIL,
              "gs/alive token" if keys.gs_alive(swarm) in tokens else "no gs/alive token"),
        Check("sim/mocap alive", PASS if keys.sim_alive(swarm) in tokens else FAIL,
              "sim/alive token (simulator or mocap bridge)"
              if keys.sim_alive(swarm) in tokens else "no sim/alive token: no bearing source"),
        Check("agents alive", PASS if len(agents) >= expect_agents else FAIL,
              f"{len(agents)} alive {agents}" + (f", expected >= {expect_agents}"
                                                 if expect_agents else "")),
    ]
    return checks, rtt


class StreamWatch:
    """Counts gs/heartbeat (with receipt - stamp) and sim/<id>/bearings during a window."""

    def __init__(self, bus: Bus) -> None:
        self.offsets: list[float] = []
        self.bearings: dict[int, list[float]] = {}
        self.missing: dict[int, int] = {}
        bus.subscribe(keys.gs_heartbeat(bus.swarm), m.GsHeartbeat, self._on_heartbeat)
        bus.subscribe(keys.expr(bus.swarm, keys.Kind.SIM_BEARINGS), m.SimBearings,
                      self._on_bearings)

    def _on_heartbeat(self, msg: m.GsHeartbeat, _key: str) -> None:
        self.offsets.append(time.time() - msg.stamp_s)

    def _on_bearings(self, msg: m.SimBearings, _key: str) -> None:
        self.bearings.setdefault(msg.agent_id, []).append(time.monotonic())
        if msg.missing:
            self.missing[msg.agent_id] = self.missing.get(msg.agent_id, 0) + 1


def check_clock(watch: StreamWatch, rtt_s: float, max_offset_ms: float) -> Check:
    if not watch.offsets:
        return Check("clock offset to gs", FAIL, "no gs/heartbeat received")
    one_way_ms = 1e3 * rtt_s / 2
    offset_ms = 1e3 * float(np.median(watch.offsets)) - one_way_ms
    status = PASS if abs(offset_ms) <= max_offset_ms else FAIL
    return Check("clock offset to gs", status,
                 f"{offset_ms:+.1f} ms (local - gs, {len(watch.offsets)} heartbeats, "
                 f"~{one_way_ms:.1f} ms one-way removed; limit {max_offset_ms:g} ms)")


def check_bearings(watch: StreamWatch, agent_id: int | None, expected_hz: float,
                   window_s: float) -> Check:
    ids = [agent_id] if agent_id is not None else sorted(watch.bearings)
    if not ids:
        return Check("bearings rate", FAIL, "no sim/<id>/bearings received")
    parts, ok = [], True
    for i in ids:
        stamps = watch.bearings.get(i, [])
        rate = (len(stamps) - 1) / (stamps[-1] - stamps[0]) if len(stamps) > 2 else 0.0
        ok &= rate >= 0.8 * expected_hz
        flagged = f", {watch.missing[i]} with missing" if watch.missing.get(i) else ""
        parts.append(f"{i}: {rate:.1f} Hz{flagged}")
    return Check("bearings rate", PASS if ok else FAIL,
                 f"{'; '.join(parts)} (expected {expected_hz:g} Hz, {window_s:.1f} s window)")


# --- MAVSDK -------------------------------------------------------------------------------

def check_mavsdk(url: str, timeout_s: float) -> list[Check]:
    from mavsdk import ComponentType, Configuration, Mavsdk
    from mavsdk.plugins.param import Param
    from mavsdk.plugins.telemetry import FlightMode, Telemetry

    mavsdk = Mavsdk(Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER))
    result = mavsdk.add_any_connection(url)
    if int(result) != 0:
        return [Check("mavsdk link", FAIL, f"cannot open {url}: {result!r}")]
    system = mavsdk.first_autopilot(timeout_s)
    if system is None:
        return [Check("mavsdk link", FAIL, f"no autopilot on {url} within {timeout_s:.1f} s")]
    checks = [Check("mavsdk link", PASS, f"autopilot on {url}")]
    telemetry = Telemetry(system)
    seen: dict[str, Any] = {}
    telemetry.subscribe_armed(lambda a, _ud: seen.__setitem__("armed", bool(a)))
    telemetry.subscribe_flight_mode(
        lambda f, _ud: seen.__setitem__("mode", FlightMode(f).name.lower()))
    if wait_for(lambda: "armed" in seen and "mode" in seen, min(timeout_s, 3.0)):
        checks.append(Check("vehicle state", PASS,
                            f"{'ARMED' if seen['armed'] else 'disarmed'}, mode {seen['mode']}"))
    else:
        checks.append(Check("vehicle state", FAIL, "no HEARTBEAT armed/mode telemetry"))
    checks += check_params(Param(system), timeout_s)
    return checks


def check_params(param: Any, timeout_s: float) -> list[Check]:
    deadline = time.monotonic() + max(timeout_s, 3.0)
    checks = []
    for rule in PARAMS:
        remaining = deadline - time.monotonic()
        getter = param.get_param_float if rule.kind == "float" else param.get_param_int
        done, value, error = with_timeout(partial(getter, rule.name),
                                          max(min(remaining, 2.0), 0.1))
        bad = FAIL if rule.required else WARN
        if not done or value is None:
            checks.append(Check(f"param {rule.name}", bad, f"unreadable: {error}"))
        elif rule.ok(float(value)):
            checks.append(Check(f"param {rule.name}", PASS, f"{value:g} (want {rule.expect})"))
        else:
            checks.append(Check(f"param {rule.name}", bad, f"{value:g}, want {rule.expect}"))
    return checks


# --- NMPC ---------------------------------------------------------------------------------

def check_nmpc(samples: int = 40) -> list[Check]:
    from agent.modes import SolverStatus
    from agent.nmpc import BearingNmpc, NmpcConfig, NmpcInputs
    from formation.vehicle import VehicleParams

    start = time.monotonic()
    try:
        nmpc = BearingNmpc(NmpcConfig(), VehicleParams())
    except Exception as exc:  # noqa: BLE001
        return [Check("nmpc build", FAIL, f"{type(exc).__name__}: {exc}")]
    checks = [Check("nmpc build", PASS, f"BearingNmpc in {time.monotonic() - start:.1f} s")]
    slots = nmpc.config.slots
    bearings = np.tile([1.0, 0.0, 0.0], (slots, 1))
    bearings[1 % slots] = [0.0, 1.0, 0.0]
    desired = np.tile([0.8, 0.6, 0.0], (slots, 1))
    weights = np.zeros(slots)
    weights[: min(2, slots)] = 1.0
    inputs = NmpcInputs(np.array([1.0, 0, 0, 0]), np.zeros(3), bearings, desired, weights,
                        np.full(slots, 2.0))
    times, statuses = [], set()
    for _ in range(samples):
        result = nmpc.solve(inputs)
        times.append(result.solve_ms)
        statuses.add(result.status)
    p50, p95 = (float(np.percentile(times[1:], q)) for q in (50, 95))
    fraction = p95 / CONTROL_PERIOD_MS
    status = PASS if fraction <= 0.75 and statuses <= {SolverStatus.OK} else \
        WARN if p50 <= CONTROL_PERIOD_MS else FAIL
    checks.append(Check("nmpc solve time", status,
                        f"p50 {p50:.1f} ms, p95 {p95:.1f} ms = {fraction:.0%} of the "
                        f"{CONTROL_PERIOD_MS:g} ms period (status {', '.join(sorted(statuses))})"))
    return checks


# --- the command --------------------------------------------------------------------------

def render(checks: list[Check], console: Console) -> None:
    table = Table(title="formation doctor")
    for column in ("check", "result", "detail"):
        table.add_column(column)
    styles = {PASS: "green", WARN: "yellow", FAIL: "bold red", SKIP: "dim"}
    for c in checks:
        table.add_row(c.name, f"[{styles[c.status]}]{c.status}[/]", c.detail)
    console.print(table)


def run_checks(*, config: zenoh.Config, endpoints: str, swarm: str, mavsdk_url: str | None,
               agent_id: int | None, expect_agents: int, timeout_s: float, bearing_hz: float,
               max_clock_ms: float, nmpc: bool) -> list[Check]:
    checks, session = check_zenoh(config, endpoints, timeout_s)
    if session is not None:
        bus = Bus(session, swarm, "doctor")
        try:
            watch = StreamWatch(bus)
            window = min(timeout_s, 2.5)
            started = time.monotonic()
            member_checks, rtt = check_members(session, swarm, expect_agents, timeout_s)
            time.sleep(max(0.0, window - (time.monotonic() - started)))
            checks += member_checks
            checks.append(check_clock(watch, rtt, max_clock_ms))
            checks.append(check_bearings(watch, agent_id, bearing_hz, window))
        finally:
            bus.close()
    else:
        checks.append(Check("swarm checks", SKIP, "no zenoh session"))
    if mavsdk_url:
        done, result, error = with_timeout(lambda: check_mavsdk(mavsdk_url, timeout_s),
                                           timeout_s + 3.0 + 2.0 * len(PARAMS))
        checks += result if done and result else [Check("mavsdk link", FAIL, error)]
    else:
        checks.append(Check("mavsdk link", SKIP, "no --mavsdk-url"))
    if nmpc:
        checks += check_nmpc()
    return checks


def doctor(
    zenoh_connect: list[str] = typer.Option([], help="Endpoint(s) to dial (peer mode)."),
    zenoh_config: Path | None = typer.Option(None, help="Zenoh JSON5 config (deployment)."),
    security_dir: Path | None = typer.Option(None),
    config: Path | None = typer.Option(None, help="A vehicle's agent TOML: id, swarm, "
                                       "mavsdk_url and zenoh_config from it."),
    mavsdk_url: str | None = typer.Option(None, help="Check this MAVSDK link (not while the "
                                          "agent holds the port)."),
    agent_id: int | None = typer.Option(None, "--id", help="Check this agent's bearings."),
    swarm: str = typer.Option(DEFAULT_SWARM),
    expect_agents: int = typer.Option(0, help="Fail with fewer live agents than this."),
    bearing_rate: float = typer.Option(50.0, help="Expected bearing rate (Hz)."),
    max_clock_offset_ms: float = typer.Option(10.0, help="Clock offset limit (ms)."),
    nmpc: bool = typer.Option(True, help="Build the NMPC and time its solves."),
    timeout: float = typer.Option(5.0, help="Give up on any one peer after this long (s)."),
    json_out: Path | None = typer.Option(None, help="Also write the results as JSON."),
) -> None:
    """Check Zenoh, members, clock, bearings, the PX4 link and the NMPC; exit 1 on a FAIL."""
    from transport.session import DEFAULT_ENDPOINT

    try:
        if config is not None:
            from agent.vehicle_config import load_agent_config

            vehicle = load_agent_config(config)
            agent_id = vehicle.id if agent_id is None else agent_id
            swarm = vehicle.swarm or swarm if swarm == DEFAULT_SWARM else swarm
            mavsdk_url = mavsdk_url or vehicle.mavsdk_url
            zenoh_config = zenoh_config or vehicle.zenoh_config
        zconfig = runtime_config(zenoh_config, zenoh_connect or None, security_dir=security_dir)
    except ConfigError as exc:
        typer.echo(f"error: {exc}", err=True)
        raise typer.Exit(2) from None
    endpoints = str(zenoh_config) if zenoh_config else ", ".join(zenoh_connect or
                                                                  [DEFAULT_ENDPOINT])
    checks = run_checks(config=zconfig, endpoints=endpoints, swarm=swarm, mavsdk_url=mavsdk_url,
                        agent_id=agent_id, expect_agents=expect_agents, timeout_s=timeout,
                        bearing_hz=bearing_rate, max_clock_ms=max_clock_offset_ms, nmpc=nmpc)
    render(checks, Console(width=140))
    if json_out:
        json_out.write_text(json.dumps([c.__dict__ for c in checks], indent=1))
    failed = [c.name for c in checks if c.status == FAIL]
    typer.echo(f"doctor: {len(failed)} failed" + (f": {', '.join(failed)}" if failed else ""))
    sys.stdout.flush()
    sys.stderr.flush()
    # MAVSDK's threads and any abandoned (timed-out) call can hold the interpreter at exit
    os._exit(1 if failed else 0)

"""Network faults between separate hosts: every agent, the simulator and the ground station in
its own network namespace, linked to a Zenoh router over veth, through tests/faultproxy.py.

Topology (root namespace: the router on 127.0.0.1, one proxy per process, the observer):

    ns agent-i --veth 10.A.k.2 -> 10.A.k.1 (proxy k) --> router udp/127.0.0.1:R
    ns sim, ns gs: the same, with clean proxies
    vehicle="mavsdk": vehicle i's MAVLink on a veth pair straight from ns sim to ns agent-i
    (10.A.200+i.1 -> .2): the onboard serial link to PX4, which no radio fault touches

Every process is a Zenoh client on the udp/ (best-effort) link, so a dropped datagram is a
lost Zenoh batch. Faults go on the agents' and the ground station's links (the radio); the
simulator's link stays clean: it stands for each vehicle's onboard sensors and autopilot.
Faults start after every session is up, before the 'start' command. Table: docs/reliability.md.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import time
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from formation.metrics import error_to_angle_deg, final_error, time_to_threshold, within_threshold
from protocol import keys
from protocol import messages as m
from tests.conftest import free_port
from tests.faultproxy import Faults, UdpFaultProxy
from tests.swarm_harness import TestSwarm, wait_for
from transport.zenoh_config import client_settings

IDS = [0, 1, 2]
NAMES = ["sim", "gs", *[f"agent-{i}" for i in IDS]]
RESULTS = Path(os.environ.get("RELIABILITY_RESULTS", "/tmp/reliability-network.jsonl"))


def run(*cmd: str) -> None:
    subprocess.run(cmd, check=True, capture_output=True)


class Namespaces:
    """One network namespace per process, a veth pair each to the root namespace."""

    def __init__(self, tag: str, names: list[str]) -> None:
        self.tag, self.names = tag, names
        self.subnet = 100 + os.getpid() % 100
        self.made: list[str] = []

    def ns(self, k: int) -> str:
        return f"rl{self.tag}{k}"

    def host_ip(self, k: int) -> str:
        return f"10.{self.subnet}.{k + 1}.1"

    def __enter__(self) -> Namespaces:
        for k in range(len(self.names)):
            ns, veth = self.ns(k), f"vr{self.tag}{k}"
            run("ip", "netns", "add", ns)
            self.made.append(ns)
            run("ip", "link", "add", veth, "type", "veth", "peer", "name", f"{veth}p")
            run("ip", "link", "set", f"{veth}p", "netns", ns)
            run("ip", "addr", "add", f"{self.host_ip(k)}/30", "dev", veth)
            run("ip", "link", "set", veth, "up")
            for cmd in (["ip", "addr", "add", f"10.{self.subnet}.{k + 1}.2/30", "dev",
                         f"{veth}p"], ["ip", "link", "set", f"{veth}p", "up"],
                        ["ip", "link", "set", "lo", "up"]):
                run("ip", "netns", "exec", ns, *cmd)
        return self

    def direct_link(self, a: int, b: int, index: int) -> str:
        """A veth pair between namespaces a and b (10.S.200+index.1 and .2); b's address."""
        veth, net = f"vd{self.tag}{index}", f"10.{self.subnet}.{200 + index}"
        run("ip", "link", "add", veth, "type", "veth", "peer", "name", f"{veth}p")
        for end, k, host in ((veth, a, 1), (f"{veth}p", b, 2)):
            run("ip", "link", "set", end, "netns", self.ns(k))
            run("ip", "netns", "exec", self.ns(k), "ip", "addr", "add", f"{net}.{host}/30",
                "dev", end)
            run("ip", "netns", "exec", self.ns(k), "ip", "link", "set", end, "up")
        return f"{net}.2"

    def __exit__(self, *_exc: object) -> None:
        for k, ns in enumerate(self.made):
            subprocess.run(["ip", "link", "del", f"vr{self.tag}{k}"], capture_output=True)
            subprocess.run(["ip", "netns", "del", ns], capture_output=True)


def namespaces_available() -> str | None:
    if shutil.which("ip") is None or os.geteuid() != 0:
        return "needs root and iproute2 to create network namespaces"
    probe = f"rlprobe{os.getpid()}"
    result = subprocess.run(["ip", "netns", "add", probe], capture_output=True, text=True)
    if result.returncode != 0:
        return f"cannot create network namespaces: {result.stderr.strip()}"
    subprocess.run(["ip", "netns", "del", probe], capture_output=True)
    return None


SKIP = namespaces_available()
pytestmark = [pytest.mark.serial, pytest.mark.skipif(SKIP is not None, reason=SKIP or "")]


def mavlink_links(nets: Namespaces, base_port: int) -> dict[str, list[str]]:
    """Each vehicle's MAVLink link: a veth pair straight from the simulator's namespace to its
    agent's (the onboard serial link to PX4: no proxy, no radio fault); the processes' args."""
    sim_k, hosts, extra = NAMES.index("sim"), [], {}
    for index, agent_id in enumerate(IDS):
        agent_ip = nets.direct_link(sim_k, NAMES.index(f"agent-{agent_id}"), index)
        hosts.append(agent_ip)
        extra[f"agent-{agent_id}"] = ["--mavsdk-url", f"udpin://0.0.0.0:{base_port + index}"]
    extra["sim"] = ["--mavlink-bind", "0.0.0.0",
                    *[arg for host in hosts for arg in ("--mavlink-host", host)]]
    return extra


def fly_separated(tmp: Path, faults: Faults, seconds: float = 12.0,
                  cut_agent: int | None = None, cut_s: float = 2.0,
                  vehicle: str = "zenoh", faults_for_cut: Faults | None = None) -> dict:
    """Start a namespaced swarm, degrade the links, send 'start', fly; measure. Then, with
    `cut_agent`, cut that agent's link (after switching every faulty link to
    `faults_for_cut`, if given) and measure the hold and the rejoin."""
    router_port, tag = free_port(), f"{os.getpid() % 1000}{free_port() % 100}"
    clean = {n: Faults() for n in NAMES}
    # One Faults per link: a cut of one agent's link must not cut the others (it did).
    link = {n: (clean[n] if n == "sim" else replace(faults)) for n in NAMES}
    base_port = 20000 + free_port() % 20000
    with Namespaces(tag, NAMES) as nets:
        proxies, configs, extra = {}, {}, {"gs": ["--start-when-alive", "0"]}
        if vehicle == "mavsdk":
            extra.update(mavlink_links(nets, base_port))
        for k, name in enumerate(NAMES):
            port = free_port()
            proxy = UdpFaultProxy((nets.host_ip(k), port), ("127.0.0.1", router_port),
                                  clean[name], seed=k)
            proxy.start()
            proxies[name] = proxy
            settings = client_settings([f"udp/{nets.host_ip(k)}:{port}"])
            settings["transport"]["unicast"] = {"open_timeout": 1000}
            configs[name] = tmp / f"zenoh-{name}.json5"
            configs[name].write_text(json.dumps(settings))
        swarm = TestSwarm(tmp, 3, router_port=router_port, mode="client", swarm="net",
                          router_listen=[f"tcp/127.0.0.1:{router_port}",
                                         f"udp/127.0.0.1:{router_port}"],
                          netns={n: nets.ns(k) for k, n in enumerate(NAMES)},
                          configs=configs, extra=extra, vehicle=vehicle,
                          mavlink_base_port=base_port)
        try:
            with swarm:
                swarm.start()
                obs = swarm.observer()
                assert wait_for(lambda: len(obs.alive) == 3 and len(obs.modes) == 3, 120.0), \
                    swarm.procs.log("agent-0")[-3000:]
                for name in NAMES:
                    proxies[name].faults = link[name]
                operator = obs.bus.publisher(keys.gs_command("net"), m.Command)
                t0 = time.time()
                start_timeout_s = 90.0 if vehicle == "mavsdk" else 30.0  # + MAVSDK take-off
                while not all(obs.modes.get(i) == "flying" for i in IDS) \
                        and time.time() - t0 < start_timeout_s:
                    operator.put(command="start", target="all")
                    time.sleep(0.3)
                t_start = time.time()
                result: dict[str, Any] = {"start_s": t_start - t0}
                time.sleep(seconds)
                t_end = time.time()
                result.update(measure(obs, t_start, t_end))
                if cut_agent is not None:
                    for name in NAMES:
                        if faults_for_cut is not None and name != "sim":
                            proxies[name].faults = replace(faults_for_cut)
                    result["cut"] = cut(obs, proxies[f"agent-{cut_agent}"], cut_agent, cut_s)
                result["proxies"] = {n: proxy_stats(p) for n, p in proxies.items()}
                swarm.stop()
                result["sim"] = swarm.sim_stats()
        finally:
            for proxy in proxies.values():
                proxy.close()
    return result


def proxy_stats(proxy: UdpFaultProxy) -> dict:
    return {k: v for k, v in vars(proxy.stats).items() if k != "lock"}


def measure(obs, t_start: float, t_end: float) -> dict:
    errors = obs.errors_since(t_start, t_end)
    with obs._lock:
        times = np.array([t for t, _ in obs.errors if t_start <= t <= t_end]) - t_start
    final = final_error(times, errors)
    return {"final_error_deg": None if final is None else float(error_to_angle_deg(final)),
            "time_to_5deg_s": time_to_threshold(times, errors) if len(errors) else None,
            "converged": within_threshold(final),
            "latency_ms_p50": obs.latency_ms(t_start, t_end, 50),
            "latency_ms_p95": obs.latency_ms(t_start, t_end, 95)}


def cut(obs, proxy: UdpFaultProxy, agent: int, seconds: float) -> dict:
    """Cut one agent's link for `seconds`: its vehicle holds (no commands: the simulator's
    failsafe), does not fly away, and the agent rejoins after."""
    t_cut = time.time()
    proxy.cut_for(seconds)
    time.sleep(seconds)
    t_back = time.time()
    back = wait_for(lambda: obs.history[agent] and obs.history[agent][-1][0] > t_back
                    and obs.history[agent][-1][1].mode == "flying", 30.0, 0.02)
    rejoin_s = time.time() - t_back
    time.sleep(3.0)
    during = obs.positions_between(t_cut, t_back)
    # Horizontal: the failsafe is designed to descend (0.4 m/s); flying away is sideways.
    moved = (float(np.linalg.norm(during[-1][agent][:2] - during[0][agent][:2]))
             if len(during) else None)
    gaps = obs.command_gaps(agent, t_cut, t_back)
    after = [(round(t - t_back, 2), st.mode, st.solver_status, st.data_ages_s)
             for t, st in obs.history[agent] if t > t_back][:3]
    return {"rejoined": bool(back), "rejoin_s": rejoin_s, "moved_m": moved, "after": after,
            "command_gap_s": gaps, "final_error_deg": obs.error_deg(1.0)}


def record(name: str, faults: Faults, result: dict, vehicle: str = "zenoh") -> None:
    row = {"setting": name, "vehicle": vehicle, "loss": faults.loss,
           "delay_ms": faults.delay_s * 1e3,
           **{k: v for k, v in result.items() if k != "proxies"}}
    with RESULTS.open("a") as f:
        f.write(json.dumps(row) + "\n")
    print(json.dumps(row))


def test_separate_hosts_converge_at_10pct_loss_and_50ms_and_a_2s_cut_holds_then_rejoins(
        tmp_path):
    """The issue's aim, in the deployment's topology (MAVSDK agents: each vehicle's MAVLink on
    its own link, the radio between every process and the router): the namespaced swarm
    converges with 10 % loss and 50 +- 10 ms delay on every agent's and the gs's udp/ link;
    then (50 ms, no loss: a rejoin under loss is not reliable on Zenoh's udp/ link, see
    docs/reliability.md) agent 1's link is cut for 2 s: its agent holds its vehicle, the others
    keep flying, and it rejoins after."""
    faults = Faults(loss=0.10, delay_s=0.05, jitter_s=0.01)
    result = fly_separated(tmp_path, faults, seconds=10.0, cut_agent=1, vehicle="mavsdk",
                           faults_for_cut=Faults(delay_s=0.05, jitter_s=0.01))
    record("aim_mavsdk_loss10_delay50_cut2", faults, result, "mavsdk")
    assert result["converged"], result
    assert not result["sim"].get("crashed"), result["sim"]
    cut_result = result["cut"]
    assert cut_result["rejoined"] and cut_result["moved_m"] < 1.0, cut_result
    assert result["proxies"]["agent-1"]["dropped_cut"] > 0
    assert result["proxies"]["agent-0"]["dropped_cut"] == 0   # only agent 1 was cut
    assert result["proxies"]["agent-0"]["dropped_loss"] > 0


SWEEP = [("loss10", Faults(loss=0.10)), ("loss30", Faults(loss=0.30)),
         ("delay50", Faults(delay_s=0.05, jitter_s=0.01)),
         ("delay100", Faults(delay_s=0.10, jitter_s=0.02)),
         ("loss10_delay50", Faults(loss=0.10, delay_s=0.05, jitter_s=0.01))]


@pytest.mark.slow
@pytest.mark.skipif(not os.environ.get("FORMATION_NETWORK_SWEEP"),
                    reason="a 5-minute measurement for docs/reliability.md; "
                           "run with FORMATION_NETWORK_SWEEP=1")
@pytest.mark.parametrize("name,faults", SWEEP, ids=[n for n, _ in SWEEP])
@pytest.mark.parametrize("vehicle", ["mavsdk", "zenoh"])
def test_network_sweep(tmp_path, vehicle: str, name: str, faults: Faults) -> None:
    """A measurement (rows appended to $RELIABILITY_RESULTS) for docs/reliability.md; the aim
    is convergence at 10 % loss and 50 ms delay."""
    result = fly_separated(tmp_path, faults, seconds=12.0, cut_agent=1, vehicle=vehicle)
    record(name, faults, result, vehicle)
    assert result["sim"].get("commands_received", 0) > 0

"""`formation view` live: a real Foxglove WebSocket client (the `websockets` library speaking
the Foxglove WebSocket protocol, schemas decoded by mcap-protobuf-support) against the view
process, fed by a real Zenoh publisher; a separate Zenoh session checks that the viewer puts
nothing on the swarm's keys.
"""

from __future__ import annotations

import base64
import json
import math
import struct
import subprocess
import threading
import time
from collections import Counter, defaultdict
from typing import Any

import numpy as np
import pytest
import zenoh
from mcap.records import Schema
from mcap_protobuf.decoder import DecoderFactory
from websockets.sync.client import ClientConnection, connect
from websockets.typing import Subprotocol

from formation.spec import load_formation, resolve_formation
from groundstation.view_live import LiveView
from launcher.swarm import formation_command
from protocol import keys
from protocol import messages as m
from tests.conftest import REPO, free_port
from transport.session import open_bus, runtime_config, swarm_router_config
from transport.zenoh_config import open_session

pytestmark = pytest.mark.serial

SUBPROTOCOL = "foxglove.sdk.v1"
"""The Foxglove WebSocket protocol's current name (foxglove-sdk servers accept only it; the
same protocol as foxglove.websocket.v1, which older viewers ask for)."""
MESSAGE_DATA = 0x01
SPEC = load_formation(resolve_formation("fig4-3"))


class FoxgloveClient:
    """A minimal Foxglove WebSocket protocol client: advertise, subscribe, message data."""

    def __init__(self, url: str, timeout_s: float = 90.0) -> None:
        deadline = time.monotonic() + timeout_s
        while True:
            try:
                self.ws: ClientConnection = connect(
                    url, subprotocols=[Subprotocol(SUBPROTOCOL)], open_timeout=5.0, legacy=True)
                break
            except OSError:
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.3)
        self.channels: dict[int, dict[str, Any]] = {}
        self.server_info: dict[str, Any] = {}
        self.notices: list[dict[str, Any]] = []  # other ops (status...), for failure messages
        self._subscriptions: dict[int, int] = {}
        self._decoders: dict[int, Any] = {}
        self._wanted: set[str] = set()
        self._heard: set[int] = set()
        """Channel ids a message arrived on."""

    def _handle_json(self, text: str) -> None:
        op = json.loads(text)
        if op["op"] == "serverInfo":
            self.server_info = op
        elif op["op"] == "advertise":
            for channel in op["channels"]:
                self.channels[channel["id"]] = channel
            if self._wanted:  # as a viewer does: a wanted topic advertised later is taken too
                self.subscribe(self._wanted)
        else:
            self.notices.append(op)
            if op["op"] == "status" and "unknown channel" in str(op.get("message", "")):
                self._resubscribe_unheard()  # the server had not registered it yet: again

    def wait_for_topics(self, topics: set[str], timeout_s: float = 30.0) -> None:
        deadline = time.monotonic() + timeout_s
        while not topics <= {c["topic"] for c in self.channels.values()}:
            assert time.monotonic() < deadline, (topics, self.channels)
            frame = self.ws.recv(timeout=max(deadline - time.monotonic(), 0.01))
            if isinstance(frame, str):
                self._handle_json(frame)

    def subscribe(self, topics: set[str]) -> None:
        """Subscribe to every advertised channel of `topics` not subscribed yet (and to the
        ones advertised later)."""
        self._wanted |= set(topics)
        taken = set(self._subscriptions.values())
        self._send_subscriptions([channel_id for channel_id, channel in self.channels.items()
                                  if channel["topic"] in topics and channel_id not in taken])

    def _resubscribe_unheard(self) -> None:
        self._send_subscriptions(sorted({c for c in self._subscriptions.values()
                                         if c not in self._heard and c in self.channels}))

    def _send_subscriptions(self, channel_ids: list[int]) -> None:
        if not channel_ids:
            return
        subs = []
        for channel_id in channel_ids:
            sub_id = len(self._subscriptions) + 1
            self._subscriptions[sub_id] = channel_id
            subs.append({"id": sub_id, "channelId": channel_id})
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))

    def decode(self, channel_id: int, payload: bytes) -> Any:
        channel = self.channels[channel_id]
        if channel["encoding"] == "json":
            return json.loads(payload)
        if channel_id not in self._decoders:
            schema = Schema(id=channel_id, name=channel["schemaName"],
                            encoding=channel["schemaEncoding"],
                            data=base64.b64decode(channel["schema"]))
            self._decoders[channel_id] = DecoderFactory().decoder_for(channel["encoding"],
                                                                      schema)
        return self._decoders[channel_id](payload)

    def collect(self, seconds: float, until: frozenset[str] | set[str] = frozenset(),
                max_s: float = 0.0) -> dict[str, list[tuple[int, Any]]]:
        """topic -> [(timestamp ns, decoded message)] for `seconds`, and on (up to `max_s`
        in all) until every topic in `until` has a message (a slow machine's swarm starts
        flying late)."""
        out: dict[str, list[tuple[int, Any]]] = defaultdict(list)
        start = time.monotonic()
        end = start + seconds

        def left_s() -> float:
            waiting = any(not out[t] for t in until)
            return (max(end, start + max_s) if waiting else end) - time.monotonic()

        while (left := left_s()) > 0:
            try:
                frame = self.ws.recv(timeout=left)
            except TimeoutError:
                break
            if isinstance(frame, str):
                self._handle_json(frame)
                continue
            assert frame[0] == MESSAGE_DATA
            sub_id, stamp_ns = struct.unpack_from("<IQ", frame, 1)
            channel_id = self._subscriptions[sub_id]
            self._heard.add(channel_id)
            out[self.channels[channel_id]["topic"]].append(
                (stamp_ns, self.decode(channel_id, bytes(frame[13:]))))
        return out

    def close(self) -> None:
        self.ws.close()


class Watcher:
    """A separate session that counts every put and liveliness token in the swarm."""

    def __init__(self, session: zenoh.Session, swarm: str) -> None:
        self.puts: Counter[str] = Counter()
        self.tokens: list[str] = []
        expr = keys.swarm_expr(swarm)
        self._subs = [session.declare_subscriber(expr, self._on_put),
                      session.liveliness().declare_subscriber(expr, self._on_token,
                                                              history=True)]

    def _on_put(self, sample: zenoh.Sample) -> None:
        self.puts[str(sample.key_expr)] += 1

    def _on_token(self, sample: zenoh.Sample) -> None:
        self.tokens.append(str(sample.key_expr))


def positions_at(k: int) -> np.ndarray:
    return SPEC.positions + np.array([0.02 * k, 0.0, 1.0])


def publish_flight(swarm: str, endpoint: str, frames: int, sent: Counter[str]) -> None:
    """The swarm's own publishers: the formation, mocap at 30 Hz, statuses at 5 Hz."""
    bus = open_bus(swarm, "gs", connect=[endpoint])
    sim = open_bus(swarm, "sim", connect=[endpoint])
    try:
        formation = bus.publisher(keys.gs_formation(swarm), m.FormationRef)
        mocap = sim.publisher(keys.sim_mocap(swarm), m.MocapFrame)
        status = {i: open_bus(swarm, f"agent/{i}", connect=[endpoint]) for i in SPEC.ids}
        status_pub = {i: b.publisher(keys.agent_status(swarm, i), m.AgentStatus)
                      for i, b in status.items()}
        for k in range(frames):
            if k % 30 == 0:
                formation.put(version=0, name=SPEC.name, ids=tuple(SPEC.ids),
                              edges=tuple(SPEC.edge_ids()),
                              desired_bearings=SPEC.desired_bearings(),
                              desired_positions=SPEC.positions, scale=1.0)
                sent[formation.key] += 1
            mocap.put(ids=tuple(SPEC.ids), positions=positions_at(k), yaws=SPEC.yaws_rad,
                      missing=())
            sent[mocap.key] += 1
            if k % 6 == 0:
                for i, pub in status_pub.items():
                    pub.put(agent_id=i, mode="flying", controller="mpc", solve_ms=1.5,
                            iterations=1, solver_status="ok", deadline_misses=0,
                            rejected_messages=0, dropped_messages=0, data_ages_s={},
                            bearing_error=0.01, battery_fraction=-1.0, link_ok=True)
                    sent[pub.key] += 1
            time.sleep(1 / 30)
        for b in status.values():
            b.close()
    finally:
        bus.close()
        sim.close()


def test_view_serves_the_scene_to_a_foxglove_client_and_puts_nothing(tmp_path):
    swarm, port, ws_port = "live", free_port(), free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    router = open_session(swarm_router_config([endpoint]))
    watcher_session = open_session(runtime_config(None, [endpoint]))
    watcher = Watcher(watcher_session, swarm)
    view = subprocess.Popen(formation_command(
        "view", "--swarm", swarm, "--zenoh-connect", endpoint, "--port", str(ws_port),
        "--duration", "60"), cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.STDOUT,
        text=True)
    client = None
    try:
        client = FoxgloveClient(f"ws://127.0.0.1:{ws_port}")
        scene_topics = {"/tf", "/poses/vehicles", "/scene/vehicles", "/scene/ghost"}
        client.wait_for_topics(scene_topics)
        advertised = {c["topic"]: c for c in client.channels.values()}
        assert advertised["/tf"]["schemaName"] == "foxglove.FrameTransforms"
        assert advertised["/scene/vehicles"]["schemaName"] == "foxglove.SceneUpdate"
        assert advertised["/tf"]["encoding"] == "protobuf"
        sent: Counter[str] = Counter()
        publisher = threading.Thread(target=publish_flight, args=(swarm, endpoint, 120, sent))
        publisher.start()
        time.sleep(1.0)
        client.wait_for_topics({"/plot/swarm", "/plot/agent/0"})
        client.subscribe(scene_topics | {"/plot/swarm", "/plot/agent/0"})
        got = client.collect(2.0)
        publisher.join()
    finally:
        if client is not None:
            client.close()
        view.terminate()
        out, _ = view.communicate(timeout=20)
    assert view.returncode == 0, out
    assert len(got["/tf"]) >= 30, {t: len(v) for t, v in got.items()}
    stamps = [t for t, _ in got["/tf"]]
    assert stamps == sorted(stamps)
    xs = []
    for _, tf in got["/tf"]:
        frames = {t.child_frame_id: t for t in tf.transforms}
        assert set(frames) == {f"agent/{i}" for i in SPEC.ids}
        offsets = [np.array([t.translation.x, t.translation.y, t.translation.z])
                   - SPEC.positions[SPEC.ids.index(int(c.split("/")[1]))]
                   for c, t in frames.items()]
        assert np.allclose(offsets, offsets[0])  # one rigid shift of the formation ...
        k = offsets[0][0] / 0.02
        assert math.isclose(k, round(k), abs_tol=1e-6) and offsets[0][2] == pytest.approx(1.0)
        xs.append(k)  # ... by a frame the publisher sent
    assert xs == sorted(xs)
    entity = got["/scene/vehicles"][-1][1].entities[0]
    assert entity.frame_id.startswith("agent/") and "flying" in entity.texts[0].text
    assert got["/scene/ghost"] and got["/plot/agent/0"][-1][1]["solve_ms"] == 1.5
    assert got["/plot/swarm"][-1][1]["bearing_error"] < 1e-9
    assert "Foxglove WebSocket on ws://127.0.0.1" in out and "0 dropped" in out, out
    # read-only: every put in the swarm's key space is one the publisher made (a put the
    # watcher joined too late for may be missing, none may be extra); no liveliness token
    time.sleep(0.5)
    assert set(watcher.puts) <= set(sent)
    assert all(watcher.puts[k] <= n for k, n in sent.items()), (watcher.puts, sent)
    assert sum(watcher.puts.values()) >= 0.9 * sum(sent.values())
    assert not watcher.tokens
    watcher_session.close()
    router.close()


def test_a_full_queue_drops_and_counts_instead_of_blocking():
    swarm, port = "flood", free_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    router = open_session(swarm_router_config([endpoint]))
    session = open_session(runtime_config(None, [endpoint]))
    view = LiveView(session, swarm, port=0, queue_size=4)
    sim = open_bus(swarm, "sim", connect=[endpoint])
    try:
        time.sleep(1.0)
        mocap = sim.publisher(keys.sim_mocap(swarm), m.MocapFrame)
        for k in range(2000):
            mocap.put(ids=tuple(SPEC.ids), positions=positions_at(k), yaws=SPEC.yaws_rad,
                      missing=())
        last, deadline = -1, time.monotonic() + 10
        while view.received != last and time.monotonic() < deadline:
            last = view.received
            time.sleep(0.5)
    finally:
        view.close()
        sim.close()
        session.close()
        router.close()
    assert view.received > 1000  # DROP congestion control may lose some on the way
    assert view.dropped > 0
    assert view.feed.decoded + view.dropped == view.received

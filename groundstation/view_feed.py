"""Raw swarm samples in, encoded scene messages out: the one pipeline that the recorder, the
converter (`formation view FILE`) and the live server (`formation view`) share.

Only the kinds the scene reads (view_scene.SCENE_KINDS) are decoded, with the protocol's
decoder; a payload that does not decode is counted in `undecodable` and dropped. Every mocap
frame gives the transforms, the poses and the swarm's error; the scene (models, rays,
ghost, predictions, arena) follows at most `scene_hz`; every status gives its agent's plot.
"""

from __future__ import annotations

from collections.abc import Callable

from groundstation.view_foxglove import Encoded, agent_plot, pose_messages, scene_messages
from groundstation.view_scene import SCENE_KINDS, SceneState
from protocol import keys
from protocol import messages as m
from protocol.codec import decode
from protocol.errors import ProtocolError

SCENE_HZ = 10.0
Sink = Callable[[Encoded, int], None]
"""Takes an encoded scene message and its log time (ns)."""


class SceneFeed:
    def __init__(self, sink: Sink, state: SceneState | None = None,
                 scene_hz: float = SCENE_HZ) -> None:
        self.sink = sink
        self.state = state or SceneState()
        self.period_ns = int(1e9 / scene_hz)
        self._last_scene_ns: int | None = None
        self.decoded = 0
        self.undecodable = 0
        self.written = 0

    def feed(self, key: str, payload: bytes, stamp_ns: int) -> None:
        """One sample as it crossed Zenoh (key, payload) at log time stamp_ns."""
        try:
            kind, _ = keys.parse_key(key)
        except ProtocolError:
            return
        if kind not in SCENE_KINDS:
            return
        try:
            msg = decode(payload)
        except ProtocolError:
            self.undecodable += 1
            return
        self.decoded += 1
        self.state.ingest(msg)
        if isinstance(msg, m.AgentStatus):
            self._emit(agent_plot(msg), stamp_ns)
        elif isinstance(msg, m.MocapFrame):
            self._on_frame(stamp_ns)

    def _on_frame(self, stamp_ns: int) -> None:
        scene = self.state.scene(stamp_ns)
        for item in pose_messages(scene):
            self._emit(item, stamp_ns)
        last = self._last_scene_ns
        if last is None or stamp_ns - last >= self.period_ns or stamp_ns < last:
            self._last_scene_ns = stamp_ns
            for item in scene_messages(scene):
                self._emit(item, stamp_ns)

    def _emit(self, item: Encoded, stamp_ns: int) -> None:
        self.sink(item, stamp_ns)
        self.written += 1

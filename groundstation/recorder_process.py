"""The swarm recorder: every sample of formation/<swarm>/** into MCAP, raw.

A raw zenoh subscriber (not the validating Bus) takes every payload as it crossed the wire;
its schema name is the payload's msgpack "type" tag. Nothing is validated or dropped here:
a payload without a readable type tag is still written (schema: the key's documented
message type, else "unknown") and counted in `undecodable`. Liveliness tokens are written
on their `.../alive` key as msgpack {"type": "Liveliness", "alive": bool}. Samples are
queued by the zenoh callback and written by one thread, so a slow disk never stalls zenoh.

Next to the raw channels the same thread writes the swarm's scene with Foxglove schemas
(groundstation/view_feed.py: /tf, /scene/*, /plot/*), so Foxglove and Rerun open the file.
"""

from __future__ import annotations

import logging
import queue
import threading
import time
from collections import Counter
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import zenoh

from groundstation.recording import McapRecorder
from groundstation.view_feed import SceneFeed
from groundstation.view_foxglove import Encoded
from groundstation.view_scene import SceneState
from protocol import keys
from protocol.errors import ProtocolError
from protocol.messages import MESSAGE_TYPES

LOG = logging.getLogger("groundstation")
LIVELINESS = "Liveliness"


def type_tag(payload: bytes) -> str | None:
    """The message type named by a payload, without validating anything else."""
    try:
        value = msgpack.unpackb(payload, raw=False)
    except Exception:  # noqa: BLE001 - garbage of any kind is just "undecodable"
        return None
    tag = value.get("type") if isinstance(value, dict) else None
    return tag if isinstance(tag, str) and tag in MESSAGE_TYPES else None


def key_schema_name(key: str) -> str:
    try:
        schema = keys.schema_for(keys.parse_key(key)[0])
    except ProtocolError:
        return "unknown"
    return schema.__name__ if schema is not None else LIVELINESS


def json_schema(type_name: str) -> dict[str, Any]:
    """A JSON Schema of the decoded msgpack map: its fields, all required."""
    cls = MESSAGE_TYPES.get(type_name)
    names = ["v", "type", *(n for n, _ in cls.field_specs())] if cls else ["type", "alive"]
    return {"type": "object", "title": type_name, "required": names}


class SwarmRecorder:
    """Records a swarm's key space on an open zenoh session until `close()`."""

    def __init__(self, session: zenoh.Session, swarm: str, path: str | Path,
                 metadata: dict[str, str] | None = None, *, scene: bool = True,
                 arena: tuple[np.ndarray, np.ndarray] | None = None) -> None:
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.recorder = McapRecorder(self.path, metadata={"swarm": swarm, **(metadata or {})})
        self.scene = SceneFeed(self._write_scene, SceneState(arena=arena)) if scene else None
        self.undecodable = 0
        self.counts: Counter[str] = Counter()
        self._queue: queue.SimpleQueue[tuple[str, bytes, int] | None] = queue.SimpleQueue()
        self._writer = threading.Thread(target=self._drain, name="recorder", daemon=True)
        self._writer.start()
        expr = keys.swarm_expr(swarm)
        self._subscribers = [
            session.declare_subscriber(expr, self._on_sample),
            session.liveliness().declare_subscriber(expr, self._on_token, history=True),
        ]
        self._closed = False

    def _on_sample(self, sample: zenoh.Sample) -> None:
        self._queue.put((str(sample.key_expr), sample.payload.to_bytes(), time.time_ns()))

    def _on_token(self, sample: zenoh.Sample) -> None:
        alive = sample.kind == zenoh.SampleKind.PUT
        payload = msgpack.packb({"type": LIVELINESS, "alive": alive})
        self._queue.put((str(sample.key_expr), payload, time.time_ns()))

    def _drain(self) -> None:
        while (item := self._queue.get()) is not None:
            key, payload, stamp_ns = item
            name = LIVELINESS if key.endswith("/alive") else type_tag(payload)
            if name is None:
                self.undecodable += 1
                name = key_schema_name(key)
            self.counts[name] += 1
            try:
                self.recorder.write(key, payload, stamp_ns, message_type=name,
                                    json_schema=json_schema(name))
                if self.scene is not None:
                    self.scene.feed(key, payload, stamp_ns)
            except Exception:  # noqa: BLE001 - keep recording the rest
                LOG.exception("recording %s failed", key)

    def _write_scene(self, item: Encoded, stamp_ns: int) -> None:
        self.recorder.write_encoded(item.topic, item.data, stamp_ns, item.schema)

    @property
    def messages_written(self) -> int:
        return self.recorder.messages_written

    def close(self) -> None:
        """Undeclare, write what is queued, add the counters as metadata, finish the file."""
        if self._closed:
            return
        self._closed = True
        for subscriber in self._subscribers:
            try:
                subscriber.undeclare()
            except Exception:  # noqa: BLE001
                pass
        self._queue.put(None)
        self._writer.join(10.0)
        self.recorder.add_metadata("recorder", {
            "messages": str(self.recorder.messages_written),
            "undecodable": str(self.undecodable),
            "scene_messages": str(self.scene.written if self.scene else 0),
            **{f"count.{k}": str(v) for k, v in sorted(self.counts.items())}})
        self.recorder.close()

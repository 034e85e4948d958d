"""`formation view`: a live Foxglove WebSocket server (foxglove-sdk) showing a running swarm.

Read-only: one raw zenoh subscriber on formation/<swarm>/** and nothing declared that puts
(no publisher, no liveliness token). The zenoh callback only queues the sample; when the
queue is full the sample is dropped and counted (`dropped`), so a slow viewer never stalls
the swarm's session. One thread decodes and builds the scene (view_feed.SceneFeed) and logs
it on the server's channels; the server keeps a bounded backlog per client and drops the
oldest message for a slow client.
"""

from __future__ import annotations

import logging
import queue
import threading
import time

import foxglove
import numpy as np
import zenoh

from groundstation.recording import ChannelSchema
from groundstation.view_feed import SceneFeed
from groundstation.view_foxglove import PROTOBUF_TOPICS, Encoded, protobuf_schema
from groundstation.view_scene import SceneState
from protocol import keys

LOG = logging.getLogger("view")
DEFAULT_PORT = 8765
QUEUE_SIZE = 4096


class FoxgloveLiveSink:
    """Encoded scene messages onto a foxglove-sdk server's channels (one per topic)."""

    def __init__(self, context: foxglove.Context) -> None:
        self.context = context
        self.channels: dict[str, foxglove.Channel] = {}
        for topic, cls in PROTOBUF_TOPICS.items():
            self._channel(topic, protobuf_schema(cls))

    def _channel(self, topic: str, schema: ChannelSchema) -> foxglove.Channel:
        if topic not in self.channels:
            self.channels[topic] = foxglove.Channel(
                topic, message_encoding=schema.message_encoding, context=self.context,
                schema=foxglove.Schema(name=schema.name, encoding=schema.encoding,
                                       data=schema.data))
        return self.channels[topic]

    def __call__(self, item: Encoded, stamp_ns: int) -> None:
        self._channel(item.topic, item.schema).log(item.data, log_time=stamp_ns)


class LiveView:
    """Serves the scene of `swarm` on ws://host:port until `close()`."""

    def __init__(self, session: zenoh.Session, swarm: str, *, host: str = "127.0.0.1",
                 port: int = DEFAULT_PORT, arena: tuple[np.ndarray, np.ndarray] | None = None,
                 queue_size: int = QUEUE_SIZE) -> None:
        self.context = foxglove.Context()
        self.server = foxglove.start_server(name=f"formation {swarm}", host=host, port=port,
                                            context=self.context)
        self.host = host
        self.feed = SceneFeed(FoxgloveLiveSink(self.context), SceneState(arena=arena))
        self.received = 0
        self.dropped = 0
        self._queue: queue.Queue[tuple[str, bytes, int] | None] = queue.Queue(queue_size)
        self._worker = threading.Thread(target=self._drain, name="view", daemon=True)
        self._worker.start()
        self._subscriber = session.declare_subscriber(keys.swarm_expr(swarm), self._on_sample)
        self._closed = False

    @property
    def address(self) -> str:
        return f"ws://{self.host}:{self.server.port}"

    def _on_sample(self, sample: zenoh.Sample) -> None:
        self.received += 1
        try:
            self._queue.put_nowait((str(sample.key_expr), sample.payload.to_bytes(),
                                    time.time_ns()))
        except queue.Full:
            self.dropped += 1

    def _drain(self) -> None:
        while (item := self._queue.get()) is not None:
            try:
                self.feed.feed(*item)
            except Exception:  # noqa: BLE001 - one bad frame must not stop the view
                LOG.exception("scene update failed")

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            self._subscriber.undeclare()
        except Exception:  # noqa: BLE001
            pass
        while True:
            try:
                self._queue.put(None, timeout=0.5)
                break
            except queue.Full:
                continue
        self._worker.join(5.0)
        self.server.stop()

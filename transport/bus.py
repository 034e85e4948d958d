"""A Bus: one process's Zenoh session with typed publishers, validating subscribers and
liveliness, and counters for everything rejected or dropped."""

from __future__ import annotations

import logging
import threading
from collections.abc import Callable
from typing import Any, Generic, TypeVar

import zenoh

from protocol.codec import encode
from protocol.keys import Congestion, Kind, Priority, parse_key, qos_for
from protocol.messages import Message, Stamper
from protocol.receive import RejectCounter, SequenceTracker, receive

LOG = logging.getLogger("transport")
M = TypeVar("M", bound=Message)
POLLED_CAPACITY = 256
"""Samples a polled subscription keeps between drains (per key expression; the oldest go,
uncounted). Drained every control step (20 ms), it holds 12 800 samples/s per key: a hostile
flood below that is counted sample by sample (16 lost up to 3 % of a 1000/s flood in CI)."""

_PRIORITY = {
    Priority.REAL_TIME: zenoh.Priority.REAL_TIME,
    Priority.INTERACTIVE_HIGH: zenoh.Priority.INTERACTIVE_HIGH,
    Priority.INTERACTIVE_LOW: zenoh.Priority.INTERACTIVE_LOW,
    Priority.DATA_HIGH: zenoh.Priority.DATA_HIGH,
    Priority.DATA: zenoh.Priority.DATA,
    Priority.DATA_LOW: zenoh.Priority.DATA_LOW,
    Priority.BACKGROUND: zenoh.Priority.BACKGROUND,
}
_CONGESTION = {Congestion.BLOCK: zenoh.CongestionControl.BLOCK,
               Congestion.DROP: zenoh.CongestionControl.DROP}


class TypedPublisher(Generic[M]):
    """Publishes one message type on one key, with this sender's header (seq, stamp)."""

    def __init__(self, session: zenoh.Session, key: str, message_type: type[M],
                 sender: str, kind: Kind) -> None:
        qos = qos_for(kind)
        self.key = key
        self.message_type = message_type
        self._stamper = Stamper(sender)
        self._publisher = session.declare_publisher(
            key, congestion_control=_CONGESTION[qos.congestion],
            priority=_PRIORITY[qos.priority], express=qos.express)
        self._lock = threading.Lock()

    def put(self, **fields: Any) -> M:
        return self._put(self.message_type, fields)

    def put_trusted(self, **fields: Any) -> M:
        """put() with the message built by Message.trusted (no sender-side checks): for a
        sender that makes every value itself; the receivers validate each field."""
        return self._put(self.message_type.trusted, fields)

    def _put(self, build: Callable[..., M], fields: dict[str, Any]) -> M:
        with self._lock:
            msg = build(**fields, **self._stamper.header())
            self._publisher.put(encode(msg))
        return msg

    def undeclare(self) -> None:
        self._publisher.undeclare()


class Subscription:
    """One declared subscriber; `undeclare()` ends it (and removes it from its bus).

    A polled one (Bus.subscribe(polled=True)) queues its samples in Zenoh (a ring of
    `capacity`, the oldest dropped) and handles them only when `drain()` is called, on the
    caller's thread: no Python thread per subscription, no GIL hand-off per sample."""

    def __init__(self, bus: Bus, subscriber: Any, key_expr: str,
                 handle: Callable[[zenoh.Sample], None] | None = None) -> None:
        self.key_expr = key_expr
        self._bus = bus
        self._subscriber = subscriber
        self._handle = handle
        self._active = True
        """False once undeclared (a drain then handles nothing more)."""
        self._draining = threading.Lock()
        """One drain at a time: samples are handled in their order (the sequence check)."""

    def drain(self) -> int:
        """Handle every queued sample (decode, validate, call back) now; how many there were.
        A callback subscription has nothing queued (0)."""
        if self._handle is None:
            return 0
        count = 0
        with self._draining:
            while self._active and not self._bus._closed \
                    and (sample := self._subscriber.try_recv()) is not None:
                self._handle(sample)
                count += 1
        return count

    def undeclare(self) -> None:
        self._active = False
        if self._subscriber in self._bus._subscribers:
            self._bus._subscribers.remove(self._subscriber)
            self._subscriber.undeclare()


class Bus:
    """A process's connection to the swarm: `bus.publisher(...)`, `bus.subscribe(...)`."""

    def __init__(self, session: zenoh.Session, swarm: str, sender: str,
                 logger: logging.Logger | None = None) -> None:
        self.session = session
        self.swarm = swarm
        self.sender = sender
        self.rejects = RejectCounter(logger or LOG)
        self.received = 0
        self.ignored = 0
        """Samples on keys a subscriber declined before decoding (not addressed to us)."""
        self.callback_errors = 0
        self._subscribers: list[Any] = []
        self._tokens: list[Any] = []
        self._publishers: list[TypedPublisher[Any]] = []
        self._closed = False

    def publisher(self, key: str, message_type: type[M]) -> TypedPublisher[M]:
        kind, _ = parse_key(key, self.swarm)
        publisher = TypedPublisher(self.session, key, message_type, self.sender, kind)
        self._publishers.append(publisher)
        return publisher

    def subscribe(self, key_expr: str, message_type: type[M],
                  callback: Callable[[M, str], None],
                  accept_key: Callable[[str], bool] | None = None, *,
                  polled: bool = False, capacity: int = POLLED_CAPACITY) -> Subscription:
        """Decode, validate and sequence-check each sample; call back with (msg, key).

        This is the one place a process decodes what it receives (protocol.receive).

        A rejected sample is counted (self.rejects) and logged at most once a second per key;
        it never reaches the callback. An exception in the callback is counted and logged.
        accept_key(key), if given, is asked first: a sample on a key it declines (a
        non-neighbour's, say) is counted in self.ignored and never decoded.

        polled: the samples wait in a ring of `capacity` (the oldest dropped) until the
        returned Subscription's drain(), which runs all of the above on the caller's thread
        (a control loop that reads a stream once per step); else each sample is handled as
        it arrives, on the Zenoh thread that received it (`Callback(indirect=False)`: no
        Python thread per subscriber, so no thread wake-up and GIL hand-off per sample; a
        callback must therefore be short and never wait on the session).
        """

        tracker = SequenceTracker()
        """Its own (two subscriptions on one key would each see every sample once)."""

        def on_sample(sample: zenoh.Sample) -> None:
            key = str(sample.key_expr)
            if accept_key is not None and not accept_key(key):
                self.ignored += 1
                return
            msg = receive(sample.payload.to_bytes(), message_type, key=key,
                          tracker=tracker, rejects=self.rejects)
            if msg is None:
                return
            self.received += 1
            try:
                callback(msg, key)
            except Exception:  # noqa: BLE001 - a bad message must not kill the subscriber
                self.callback_errors += 1
                LOG.exception("callback for %s failed", key)

        if polled:
            ring = self.session.declare_subscriber(key_expr,
                                                   zenoh.handlers.RingChannel(capacity))
            self._subscribers.append(ring)
            return Subscription(self, ring, key_expr, on_sample)
        subscriber = self.session.declare_subscriber(
            key_expr, zenoh.handlers.Callback(on_sample, indirect=False))
        self._subscribers.append(subscriber)
        return Subscription(self, subscriber, key_expr)

    def declare_token(self, key: str) -> None:
        self._tokens.append(self.session.liveliness().declare_token(key))

    def watch_liveliness(self, key_expr: str, on_join: Callable[[str], None],
                         on_leave: Callable[[str], None]) -> None:
        """Calls on_join(key) for present and new tokens, on_leave(key) when one goes."""

        def on_sample(sample: zenoh.Sample) -> None:
            key = str(sample.key_expr)
            try:
                if sample.kind == zenoh.SampleKind.PUT:
                    on_join(key)
                else:
                    on_leave(key)
            except Exception:  # noqa: BLE001
                LOG.exception("liveliness callback for %s failed", key)

        self._subscribers.append(
            self.session.liveliness().declare_subscriber(key_expr, on_sample, history=True))

    def close(self) -> None:
        """Undeclare everything and close the session (needed for a clean interpreter exit)."""
        if self._closed:
            return
        self._closed = True
        for item in [*self._subscribers, *self._tokens, *self._publishers]:
            try:
                item.undeclare()
            except Exception:  # noqa: BLE001
                pass
        try:
            self.session.close()
        except Exception:  # noqa: BLE001
            pass

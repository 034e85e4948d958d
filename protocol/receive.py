"""Receiver helpers: replay / reordering protection, counted rejections, rate-limited logs.

    tracker, rejects = SequenceTracker(), RejectCounter(logger)
    msg = receive(bytes(sample.payload), AgentBearings, key=str(sample.key_expr),
                  tracker=tracker, rejects=rejects)
    if msg is None: ...          # rejected, counted, logged at most once a second per key
"""

from __future__ import annotations

import logging
import time
from collections import OrderedDict
from collections.abc import Callable
from typing import Any, TypeVar, overload

from protocol.codec import decode_unpacked, header_of, unpack
from protocol.errors import ProtocolError
from protocol.messages import Message

M = TypeVar("M", bound=Message)
_LOG = logging.getLogger("protocol")


class RateLimitedLog:
    """Logs at most once per interval_s per key, noting how many lines were suppressed."""

    def __init__(self, logger: logging.Logger | None = None, interval_s: float = 1.0,
                 clock: Callable[[], float] = time.monotonic, max_keys: int = 4096) -> None:
        self.logger = logger or _LOG
        self.interval_s = interval_s
        self._clock = clock
        self._max_keys = max_keys
        self._last: OrderedDict[str, tuple[float, int]] = OrderedDict()  # key -> (t, suppressed)

    def log(self, key: str, text: str, level: int = logging.WARNING) -> bool:
        """Log `text` for `key` unless it logged within interval_s; True if it logged."""
        now = self._clock()
        last = self._last.get(key)
        if last is not None and now - last[0] < self.interval_s:
            self._last[key] = (last[0], last[1] + 1)
            return False
        suppressed = last[1] if last else 0
        more = f" ({suppressed} more suppressed)" if suppressed else ""
        self.logger.log(level, "%s: %s%s", key, text, more)
        self._last[key] = (now, 0)
        self._last.move_to_end(key)
        while len(self._last) > self._max_keys:
            self._last.popitem(last=False)
        return True


class RejectCounter:
    """Counts rejected messages per key, and logs each key's rejections at most once a second."""

    def __init__(self, logger: logging.Logger | None = None, interval_s: float = 1.0,
                 clock: Callable[[], float] = time.monotonic) -> None:
        self._log = RateLimitedLog(logger, interval_s, clock)
        self._counts: dict[str, int] = {}
        self.total = 0

    def reject(self, key: str, reason: object) -> None:
        self._counts[key] = self._counts.get(key, 0) + 1
        self.total += 1
        self._log.log(key, f"rejected message: {reason}")

    def count(self, key: str) -> int:
        return self._counts.get(key, 0)

    def counts(self) -> dict[str, int]:
        return dict(self._counts)


class SequenceTracker:
    """Per stream (key, sender): accept only strictly increasing seq.

    A seq at or below the stream's last one is a replay or out of order and is rejected,
    unless its stamp_s is more than restart_after_s newer than the last accepted stamp: then
    the sender restarted (its counter reset) and the stream starts over from this message.
    A message stamped more than restart_after_s *older* than the last accepted one is rejected
    too (a delayed message from before a restart). Rejections are counted in `rejected`.
    """

    def __init__(self, restart_after_s: float = 1.0, max_streams: int = 4096) -> None:
        self.restart_after_s = restart_after_s
        self.max_streams = max_streams
        self._last: OrderedDict[tuple[str, str], tuple[int, float]] = OrderedDict()
        self.accepted = 0
        self.rejected = 0
        self.restarts = 0

    def _verdict(self, key: str, sender: str, seq: int, stamp_s: float) -> str:
        """'new', 'restart' or 'old' (a replay, or out of order), changing nothing."""
        last = self._last.get((key, sender))
        if last is None:
            return "new"
        last_seq, last_stamp = last
        if seq <= last_seq:
            return "old" if stamp_s <= last_stamp + self.restart_after_s else "restart"
        return "old" if stamp_s < last_stamp - self.restart_after_s else "new"

    def is_old(self, key: str, sender: str, seq: int, stamp_s: float) -> bool:
        """True if accept() would reject this header (a replay, or out of order): receive()
        asks before decoding the body, so a flood of replays costs an unpack, not a decode."""
        return self._verdict(key, sender, seq, stamp_s) == "old"

    def accept(self, key: str, msg: Message) -> bool:
        """True (and remembered) if msg is new on its stream; False (and counted) if not."""
        stream = (key, msg.sender)
        verdict = self._verdict(key, msg.sender, msg.seq, msg.stamp_s)
        if verdict == "old":
            self.rejected += 1
            return False
        self.restarts += verdict == "restart"
        self._last[stream] = (msg.seq, msg.stamp_s)
        self._last.move_to_end(stream)
        while len(self._last) > self.max_streams:
            self._last.popitem(last=False)
        self.accepted += 1
        return True

    def check(self, key: str, msg: Message) -> None:
        """Like accept, but raises ProtocolError on a rejection."""
        if not self.accept(key, msg):
            raise ProtocolError(f"{key}: replayed or out-of-order seq {msg.seq} from "
                                f"{msg.sender!r}")

    def forget(self, key: str, sender: str) -> None:
        """Drop a stream's state (e.g. when the sender's liveliness token goes away)."""
        self._last.pop((key, sender), None)


@overload
def receive(payload: Any, expected_type: type[M], *, key: str,
            tracker: SequenceTracker | None = None, rejects: RejectCounter | None = None,
            sender: str | None = None) -> M | None: ...
@overload
def receive(payload: Any, expected_type: None, *, key: str,
            tracker: SequenceTracker | None = None, rejects: RejectCounter | None = None,
            sender: str | None = None) -> Message | None: ...
def receive(payload: Any, expected_type: type[Message] | None, *, key: str,
            tracker: SequenceTracker | None = None, rejects: RejectCounter | None = None,
            sender: str | None = None) -> Message | None:
    """Decode and sequence-check one sample; None if it is rejected (counted and logged).

    sender, if given, is the only sender accepted on this key (e.g. "agent/3"). With a
    tracker, a header the tracker has already seen (a replay) is rejected before the body
    is decoded (protocol.codec.header_of). The payload is unpacked once.
    """
    try:
        raw = unpack(payload)
        if tracker is not None:
            header = header_of(raw)
            if header is not None and tracker.is_old(key, *header):
                tracker.rejected += 1
                raise ProtocolError(f"{key}: replayed or out-of-order seq {header[1]} from "
                                    f"{header[0]!r}")
        msg = decode_unpacked(raw, expected_type)
        if sender is not None and msg.sender != sender:
            raise ProtocolError(f"sender {msg.sender!r}, expected {sender!r}")
        if tracker is not None:
            tracker.check(key, msg)
    except ProtocolError as exc:
        if rejects is not None:
            rejects.reject(key, exc)
        return None
    return msg

"""MCAP recording of msgpack payloads, one channel per key.

Encoding choice: channels use message_encoding "msgpack", a well-known value of the MCAP
registry (mcap.well_known.MessageEncoding.MessagePack). msgpack has the JSON data model, so
each message type gets a schema with encoding "jsonschema" (also well-known) named after the
type, holding a JSON Schema of the decoded value; a writer that gives none gets `{}`
(any value). The payload bytes are stored unchanged, exactly as they crossed Zenoh, so a
recording replays through the same protocol decoders. Tools that cannot decode msgpack still
list channels, schemas and timings.

Scene channels (groundstation/view_*.py) sit next to the raw ones: Foxglove schemas in
protobuf (FrameTransforms, SceneUpdate, PosesInFrame) and JSON plot channels, written with
`write_encoded`. `read_recording` yields only the raw msgpack channels unless told otherwise,
so the protocol decoders (flight_log, plot, report) never see a scene message.
"""

from __future__ import annotations

import json
import threading
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, BinaryIO

from mcap.reader import NonSeekingReader, make_reader
from mcap.well_known import MessageEncoding, SchemaEncoding
from mcap.writer import CompressionType, Writer

PROFILE = ""
LIBRARY = "bearing-formations groundstation"
MAGIC = b"\x89MCAP0\r\n"
CHUNK_SIZE = 256 * 1024
"""Uncompressed bytes per chunk: a recorder killed mid-flight loses at most about this."""


RAW_ENCODINGS = (MessageEncoding.MessagePack,)
"""What `read_recording` yields by default: the payloads that crossed Zenoh."""


@dataclass(frozen=True)
class ChannelSchema:
    """A channel's encodings and schema, e.g. ("protobuf", "foxglove.SceneUpdate",
    "protobuf", <FileDescriptorSet>) or ("json", "formation.AgentPlot", "jsonschema", ...)."""

    message_encoding: str
    name: str
    encoding: str
    data: bytes


class McapRecorder:
    """Thread-safe MCAP writer; use as a context manager or call close()."""

    def __init__(self, path: str | Path, *, metadata: Mapping[str, str] | None = None,
                 compression: CompressionType = CompressionType.ZSTD,
                 chunk_size: int = CHUNK_SIZE) -> None:
        self.path = Path(path)
        self._lock = threading.Lock()
        self._file: BinaryIO | None = open(self.path, "wb")  # noqa: SIM115
        self._writer = Writer(self._file, compression=compression, chunk_size=chunk_size)
        self._writer.start(profile=PROFILE, library=LIBRARY)
        if metadata:
            self._writer.add_metadata("recording", dict(metadata))
        self._schemas: dict[str, int] = {}
        self._channels: dict[str, int] = {}
        self._sequence = 0
        self.messages_written = 0

    def _channel(self, key: str, message_type: str, json_schema: Mapping[str, Any] | None) -> int:
        if key in self._channels:
            return self._channels[key]
        schema = dict(json_schema) if json_schema is not None else {}
        schema.setdefault("title", message_type)
        return self._register(key, ChannelSchema(MessageEncoding.MessagePack, message_type,
                                                 SchemaEncoding.JSONSchema,
                                                 json.dumps(schema).encode()))

    def _register(self, key: str, schema: ChannelSchema) -> int:
        if key in self._channels:
            return self._channels[key]
        if schema.name not in self._schemas:
            self._schemas[schema.name] = self._writer.register_schema(
                name=schema.name, encoding=schema.encoding, data=schema.data)
        channel = self._writer.register_channel(
            topic=key, message_encoding=schema.message_encoding,
            schema_id=self._schemas[schema.name])
        self._channels[key] = channel
        return channel

    def _add(self, channel: int, data: bytes, stamp_ns: int, publish_ns: int) -> None:
        self._writer.add_message(channel_id=channel, log_time=int(stamp_ns), data=data,
                                 publish_time=int(publish_ns), sequence=self._sequence)
        self._sequence += 1
        self.messages_written += 1

    def write(self, key: str, payload: bytes, stamp_ns: int, *, message_type: str | None = None,
              json_schema: Mapping[str, Any] | None = None, publish_ns: int | None = None) -> None:
        """Store one msgpack payload on channel `key` at log time stamp_ns.

        message_type names the schema (default: the key's last segment); it and json_schema
        only matter on a key's first write.
        """
        with self._lock:
            if self._file is None:
                raise ValueError(f"recording {self.path} is closed")
            channel = self._channel(key, message_type or key.rsplit("/", 1)[-1], json_schema)
            self._add(channel, bytes(payload), stamp_ns,
                      stamp_ns if publish_ns is None else publish_ns)

    def write_encoded(self, topic: str, data: bytes, stamp_ns: int,
                      schema: ChannelSchema) -> None:
        """Store an already encoded message (protobuf, json) on `topic` at log time stamp_ns;
        the schema only matters on the topic's first write."""
        with self._lock:
            if self._file is None:
                raise ValueError(f"recording {self.path} is closed")
            self._add(self._register(topic, schema), bytes(data), stamp_ns, stamp_ns)

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        """A metadata record (string map), e.g. counters written at the end of a recording."""
        with self._lock:
            if self._file is None:
                raise ValueError(f"recording {self.path} is closed")
            self._writer.add_metadata(name, dict(data))

    def close(self) -> None:
        with self._lock:
            if self._file is None:
                return
            self._writer.finish()
            self._file.close()
            self._file = None

    def __enter__(self) -> McapRecorder:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def _has_summary(stream: BinaryIO) -> bool:
    try:
        return make_reader(stream).get_summary() is not None
    except Exception:  # noqa: BLE001 - a file cut short has no footer
        return False
    finally:
        stream.seek(0)


def _read_cut_short(stream: BinaryIO, keys: list[str] | None,
                    encodings: tuple[str, ...] | None) -> list[tuple[str, int, bytes]]:
    """Every complete record of a recording whose writer died before finishing it."""
    out = []
    try:
        for _schema, channel, message in NonSeekingReader(stream).iter_messages(
                topics=keys, log_time_order=False):
            if encodings is None or channel.message_encoding in encodings:
                out.append((channel.topic, message.log_time, bytes(message.data)))
    except Exception:  # noqa: BLE001 - stop at the first incomplete record
        pass
    return sorted(out, key=lambda item: item[1])


def read_recording(path: str | Path, keys: list[str] | None = None,
                   encodings: tuple[str, ...] | None = RAW_ENCODINGS
                   ) -> Iterator[tuple[str, int, bytes]]:
    """(key, log time ns, payload bytes) in log-time order, optionally only some keys; only
    the channels of these message encodings (default: the raw msgpack ones; None: all).

    A recording cut short (the recorder was killed) reads up to its last complete chunk.
    """
    with open(path, "rb") as stream:
        if not _has_summary(stream):
            if stream.read(len(MAGIC)) != MAGIC:
                raise ValueError(f"{path}: not an MCAP file")
            stream.seek(0)
            yield from _read_cut_short(stream, keys, encodings)
            return
        reader = make_reader(stream)
        for _schema, channel, message in reader.iter_messages(topics=keys, log_time_order=True):
            if encodings is None or channel.message_encoding in encodings:
                yield channel.topic, message.log_time, bytes(message.data)


def recording_metadata(path: str | Path) -> dict[str, dict[str, str]]:
    """Metadata records by name (a later record of the same name wins)."""
    with open(path, "rb") as stream:
        if not _has_summary(stream):
            return {}
        return {record.name: dict(record.metadata)
                for record in make_reader(stream).iter_metadata()}


def recording_schemas(path: str | Path) -> dict[str, tuple[str, str, str]]:
    """key -> (message encoding, schema name, schema encoding), from the summary."""
    with open(path, "rb") as stream:
        summary = make_reader(stream).get_summary()
    if summary is None:
        return {}
    out = {}
    for channel in summary.channels.values():
        schema = summary.schemas.get(channel.schema_id)
        out[channel.topic] = (channel.message_encoding, schema.name if schema else "",
                              schema.encoding if schema else "")
    return out

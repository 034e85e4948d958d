"""MCAP recording of msgpack payloads, one channel per key.

Encoding choice: channels use message_encoding "msgpack", a well-known value of the MCAP
registry (mcap.well_known.MessageEncoding.MessagePack). msgpack has the JSON data model, so
each message type gets a schema with encoding "jsonschema" (also well-known) named after the
type, holding a JSON Schema of the decoded value; a writer that gives none gets `{}`
(any value). The payload bytes are stored unchanged, exactly as they crossed Zenoh, so a
recording replays through the same protocol decoders. Tools that cannot decode msgpack still
list channels, schemas and timings.
"""

from __future__ import annotations

import json
import threading
from collections.abc import Iterator, Mapping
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
        if message_type not in self._schemas:
            schema = dict(json_schema) if json_schema is not None else {}
            schema.setdefault("title", message_type)
            self._schemas[message_type] = self._writer.register_schema(
                name=message_type, encoding=SchemaEncoding.JSONSchema,
                data=json.dumps(schema).encode())
        channel = self._writer.register_channel(
            topic=key, message_encoding=MessageEncoding.MessagePack,
            schema_id=self._schemas[message_type])
        self._channels[key] = channel
        return channel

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
            self._writer.add_message(channel_id=channel, log_time=int(stamp_ns),
                                     data=bytes(payload),
                                     publish_time=int(stamp_ns if publish_ns is None
                                                      else publish_ns),
                                     sequence=self._sequence)
            self._sequence += 1
            self.messages_written += 1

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


def _read_cut_short(stream: BinaryIO, keys: list[str] | None
                    ) -> list[tuple[str, int, bytes]]:
    """Every complete record of a recording whose writer died before finishing it."""
    out = []
    try:
        for _schema, channel, message in NonSeekingReader(stream).iter_messages(
                topics=keys, log_time_order=False):
            out.append((channel.topic, message.log_time, bytes(message.data)))
    except Exception:  # noqa: BLE001 - stop at the first incomplete record
        pass
    return sorted(out, key=lambda item: item[1])


def read_recording(path: str | Path, keys: list[str] | None = None
                   ) -> Iterator[tuple[str, int, bytes]]:
    """(key, log time ns, payload bytes) in log-time order, optionally only some keys.

    A recording cut short (the recorder was killed) reads up to its last complete chunk.
    """
    with open(path, "rb") as stream:
        if not _has_summary(stream):
            if stream.read(len(MAGIC)) != MAGIC:
                raise ValueError(f"{path}: not an MCAP file")
            stream.seek(0)
            yield from _read_cut_short(stream, keys)
            return
        reader = make_reader(stream)
        for _schema, channel, message in reader.iter_messages(topics=keys, log_time_order=True):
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

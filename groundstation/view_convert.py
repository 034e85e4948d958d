"""`formation view FILE.mcap --out FILE-view.mcap`: a raw recording with its scene added.

The raw msgpack channels are copied unchanged (so the result still replays, plots and
reports) and the scene (groundstation/view_feed.py) is rebuilt from them in log-time order;
scene channels already in the input are not copied (they are rebuilt).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from groundstation.recorder_process import LIVELINESS, json_schema, key_schema_name, type_tag
from groundstation.recording import McapRecorder, read_recording, recording_metadata
from groundstation.view_feed import SceneFeed
from groundstation.view_foxglove import Encoded
from groundstation.view_scene import SceneState


@dataclass(frozen=True)
class Converted:
    raw_messages: int
    scene_messages: int
    undecodable: int


def default_out(path: Path) -> Path:
    return path.with_name(f"{path.stem}-view.mcap")


def convert_recording(path: Path, out: Path,
                      arena: tuple[np.ndarray, np.ndarray] | None = None) -> Converted:
    """Write `out`: the raw channels of `path` and the scene built from them."""
    if out.resolve() == path.resolve():
        raise ValueError(f"{out}: the output would overwrite the input")
    metadata = recording_metadata(path)
    raw = 0
    with McapRecorder(out, metadata=metadata.get("recording")) as writer:
        def sink(item: Encoded, stamp_ns: int) -> None:
            writer.write_encoded(item.topic, item.data, stamp_ns, item.schema)

        feed = SceneFeed(sink, SceneState(arena=arena))
        for key, stamp_ns, payload in read_recording(path):
            name = LIVELINESS if key.endswith("/alive") else (type_tag(payload)
                                                              or key_schema_name(key))
            writer.write(key, payload, stamp_ns, message_type=name, json_schema=json_schema(name))
            raw += 1
            feed.feed(key, payload, stamp_ns)
        for name, data in metadata.items():
            if name != "recording":
                writer.add_metadata(name, data)
    return Converted(raw, feed.written, feed.undecodable)

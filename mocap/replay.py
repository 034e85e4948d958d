"""A recorded pose stream, played back through motioncapture's interface.

CSV: `#` comment lines, a header `t,body,x,y,z,qw,qx,qy,qz`, then one row per body per
frame; rows sharing `t` (s, from the recording's start) form one frame; a row with an
empty `body` is a frame in which nothing was seen.
JSON: {"frames": [{"t": 0.0, "bodies": {"cf0": [x, y, z, qw, qx, qy, qz]}}, ...]}.
Gaps in `t` play as gaps (no frames: the bridge flags staleness); bodies absent from a
frame are unseen (flagged missing). With loop=True the recording repeats.
"""

from __future__ import annotations

import csv
import json
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from formation.errors import ConfigError

RecordedFrame = tuple[float, dict[str, np.ndarray]]
"""(t, {body: [x, y, z, qw, qx, qy, qz]})."""


@dataclass(frozen=True)
class _Rotation:
    w: float
    x: float
    y: float
    z: float


@dataclass(frozen=True)
class _Body:
    name: str
    position: np.ndarray
    rotation: _Rotation


def load_recording(path: str | Path) -> list[RecordedFrame]:
    """Frames sorted by t; ConfigError naming the file and row on bad input."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ConfigError(path, "<file>", f"cannot read: {exc.strerror or exc}") from None
    frames = _from_json(path, text) if path.suffix == ".json" else _from_csv(path, text)
    if not frames:
        raise ConfigError(path, "<file>", "no frames")
    return sorted(frames, key=lambda f: f[0])


def _from_csv(path: Path, text: str) -> list[RecordedFrame]:
    by_t: dict[float, dict[str, np.ndarray]] = {}
    lines = [line for line in text.splitlines() if not line.lstrip().startswith("#")]
    for row_no, row in enumerate(csv.DictReader(lines), start=2):
        try:
            t = float(row["t"])
            frame = by_t.setdefault(t, {})
            if row.get("body"):
                frame[row["body"]] = np.array([float(row[k]) for k in
                                               ("x", "y", "z", "qw", "qx", "qy", "qz")])
        except (KeyError, TypeError, ValueError) as exc:
            raise ConfigError(path, f"row {row_no}", f"bad value: {exc}") from None
    return list(by_t.items())


def _from_json(path: Path, text: str) -> list[RecordedFrame]:
    try:
        return [(float(f["t"]), {str(k): np.asarray(v, float).reshape(7)
                                 for k, v in f.get("bodies", {}).items()})
                for f in json.loads(text)["frames"]]
    except (KeyError, TypeError, ValueError) as exc:
        raise ConfigError(path, "frames", f"bad frame: {exc}") from None


class ReplayMotionCapture:
    """Duck-types motioncapture.MotionCapture: waitForNextFrame() sleeps until the next
    recorded frame is due (real time x speed) and rigidBodies returns it."""

    def __init__(self, frames: list[RecordedFrame], *, loop: bool = False,
                 speed: float = 1.0) -> None:
        self.frames, self.loop, self.speed = frames, loop, speed
        times = [t for t, _ in frames]
        step = float(np.median(np.diff(times))) if len(times) > 1 else 0.1
        self.period_s = times[-1] - times[0] + step
        self._index = 0
        self._offset = -times[0]
        self._start = time.monotonic()
        self._closed = threading.Event()
        self._bodies: dict[str, _Body] = {}

    def waitForNextFrame(self) -> None:  # noqa: N802 - motioncapture's name
        if self._index >= len(self.frames):
            if not self.loop:
                self._closed.wait()  # the recording is over: no more frames, ever
                return
            self._index, self._offset = 0, self._offset + self.period_s
        t, bodies = self.frames[self._index]
        due = self._start + (t + self._offset) / self.speed
        self._closed.wait(max(0.0, due - time.monotonic()))
        self._index += 1
        self._bodies = {name: _Body(name, v[:3].copy(), _Rotation(*map(float, v[3:])))
                        for name, v in bodies.items()}

    @property
    def rigidBodies(self) -> dict[str, _Body]:  # noqa: N802
        return dict(self._bodies)

    def close(self) -> None:
        self._closed.set()

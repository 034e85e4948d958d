"""Poses and pose sources: what every source hands the bridge."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np


@dataclass(frozen=True)
class Pose:
    """One rigid body: position (3,) m in the world (ENU, z up), attitude [qw, qx, qy, qz]
    body (FLU) -> world, and stamp_s, the wall-clock time (time.time()) it was received."""

    position: np.ndarray
    quaternion: np.ndarray
    stamp_s: float

    def is_finite(self) -> bool:
        return bool(np.all(np.isfinite(self.position)) and np.all(np.isfinite(self.quaternion))
                    and np.linalg.norm(self.quaternion) > 0.5)


Frame = dict[str, Pose]
"""Body name -> pose; a body the system did not see is absent."""


class PoseSource(Protocol):
    """Blocking frame source, read on the bridge's reader thread."""

    def next_frame(self) -> Frame | None:
        """The next frame (blocks until one arrives); None when there is none for now."""
        ...

    def close(self) -> None: ...


def make_pose(position: object, quaternion: object, stamp_s: float) -> Pose:
    q = np.asarray(quaternion, float).reshape(4)
    norm = np.linalg.norm(q)
    if np.isfinite(norm) and norm > 0.5:
        q = q / norm
    return Pose(np.asarray(position, float).reshape(3).copy(), q, float(stamp_s))

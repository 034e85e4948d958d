"""Frame sources through the `motioncapture` package (libmotioncapture, as in Crazyswarm).

`MotionCaptureSource` reads any object with motioncapture's interface (`waitForNextFrame()`,
`rigidBodies` -> {name: body with .position (3,) and .rotation .w .x .y .z}): a real system
(vicon, qualisys, optitrack, vrpn, ...), the package's own mock (static bodies), or
`ReplayMotionCapture`, a recorded pose stream played back in real time (mocap/replay.py).
All three go through the same conversion, so a replay exercises the live code path.
"""

from __future__ import annotations

import time
from typing import Any, Protocol

import numpy as np

from formation.quaternion import quat_from_euler
from formation.spec import FormationSpec
from mocap.poses import Frame, make_pose

SYSTEMS = ("vicon", "qualisys", "optitrack", "optitrack_closed_source", "vrpn", "nokov",
           "motionanalysis", "fzmotion")
"""Kinds passed straight to motioncapture.connect (whichever this build was compiled with)."""


class MotionCaptureLike(Protocol):
    def waitForNextFrame(self) -> None: ...  # noqa: N802 - motioncapture's name

    @property
    def rigidBodies(self) -> dict[str, Any]: ...  # noqa: N802


class MotionCaptureSource:
    """Frames from a motioncapture object; bodies with non-finite poses count as unseen."""

    def __init__(self, mocap: MotionCaptureLike) -> None:
        self.mocap = mocap

    def next_frame(self) -> Frame | None:
        self.mocap.waitForNextFrame()
        stamp = time.time()
        frame: Frame = {}
        for name, body in dict(self.mocap.rigidBodies).items():
            r = body.rotation
            pose = make_pose(body.position, (r.w, r.x, r.y, r.z), stamp)
            if pose.is_finite():
                frame[str(name)] = pose
        return frame

    def close(self) -> None:
        close = getattr(self.mocap, "close", None)
        if close is not None:
            close()


def connect_system(kind: str, host: str | None, options: dict[str, str] | None = None
                   ) -> MotionCaptureSource:
    """motioncapture.connect(kind, {hostname: host, ...}); errors name the system and host."""
    import motioncapture

    cfg = dict(options or {})
    if host:
        cfg.setdefault("hostname", host)
    try:
        return MotionCaptureSource(motioncapture.connect(kind, cfg))
    except RuntimeError as exc:
        raise RuntimeError(f"motioncapture: cannot connect to {kind} at {host}: {exc}") from None


def mock_rigid_bodies(spec: FormationSpec, names: dict[int, str],
                      omit: tuple[int, ...] = ()) -> str:
    """motioncapture's mock `rigid_bodies` string ("name(x,y,z,qw,qx,qy,qz);...") placing
    each body at its formation's desired pose; `omit` ids are left out (unseen)."""
    parts = []
    for k, agent_id in enumerate(spec.ids):
        if agent_id in omit:
            continue
        q = quat_from_euler(0.0, 0.0, float(spec.yaws_rad[k]))
        values = [*np.asarray(spec.positions[k], float), *np.asarray(q, float)]
        parts.append(f"{names[agent_id]}(" + ",".join(f"{v:.6f}" for v in values) + ")")
    return ";".join(parts)


def connect_mock(rigid_bodies: str, rate_hz: float) -> MotionCaptureSource:
    """The motioncapture package's own mock: static bodies at `rate_hz` frames a second."""
    import motioncapture

    cfg = {"rigid_bodies": rigid_bodies, "frequency": str(max(1, round(rate_hz)))}
    return MotionCaptureSource(motioncapture.connect("mock", cfg))

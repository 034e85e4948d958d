"""Poses from PX4 telemetry over MAVSDK: one connection (one UDP port) per vehicle.

Attitude from ATTITUDE_QUATERNION, position from LOCAL_POSITION_NED (`local`: every vehicle's
EKF shares one frame, e.g. fed by motion capture, or the simulator's endpoint) or from
GLOBAL_POSITION_INT (`global`: PX4 SITL, where each instance's local origin is its own spawn
point) projected onto a flat ENU frame around `origin` (lat, lon, alt; default: the first fix
received). NED/FRD cross to ENU/FLU through formation.frames only. Connections are made on
background threads, so a missing vehicle only makes its own body unseen.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from typing import TYPE_CHECKING

import numpy as np

from formation.frames import ned_to_enu, quat_ned_frd_to_enu_flu
from mocap.poses import Frame, make_pose

if TYPE_CHECKING:
    from mavsdk.plugins.telemetry import Position, PositionVelocityNed, Quaternion

LOG = logging.getLogger("mocap.px4")
EARTH_RADIUS_M = 6378137.0
POSITION_MODES = ("local", "global")


def default_px4_url(agent_id: int, host: str = "0.0.0.0", base_port: int = 14540) -> str:
    return f"udpin://{host}:{base_port + agent_id}"


def geodetic_to_enu(lat_deg: float, lon_deg: float, alt_m: float,
                    origin: tuple[float, float, float]) -> np.ndarray:
    """Flat-earth (equirectangular) ENU offset from origin: mm-accurate over an arena."""
    lat0, lon0, alt0 = origin
    east = math.radians(lon_deg - lon0) * EARTH_RADIUS_M * math.cos(math.radians(lat0))
    north = math.radians(lat_deg - lat0) * EARTH_RADIUS_M
    return np.array([east, north, alt_m - alt0])


class _Vehicle:
    def __init__(self, name: str, url: str) -> None:
        self.name, self.url = name, url
        self.lock = threading.Lock()
        self.q_enu_flu: np.ndarray | None = None
        self.position: np.ndarray | None = None
        self.stamp_s = 0.0
        self.mavsdk: object | None = None
        self.telemetry: object | None = None


class Px4Source:
    """PoseSource over MAVSDK; next_frame() returns every vehicle heard from, at poll_hz."""

    def __init__(self, urls: dict[str, str], *, position: str = "local",
                 origin: tuple[float, float, float] | None = None, poll_hz: float = 50.0,
                 connect_timeout_s: float = 3600.0) -> None:
        if position not in POSITION_MODES:
            raise ValueError(f"position must be local or global, got {position!r}")
        self.mode, self.origin, self.poll_s = position, origin, 1.0 / poll_hz
        self._origin_lock = threading.Lock()
        self._closed = threading.Event()
        self.vehicles = [_Vehicle(name, url) for name, url in urls.items()]
        for vehicle in self.vehicles:
            threading.Thread(target=self._connect, args=(vehicle, connect_timeout_s),
                             name=f"px4-{vehicle.name}", daemon=True).start()

    def _connect(self, vehicle: _Vehicle, timeout_s: float) -> None:
        from mavsdk import ComponentType, Configuration, Mavsdk
        from mavsdk.plugins.telemetry import Telemetry

        config = Configuration.create_with_component_type(ComponentType.COMPANION_COMPUTER)
        vehicle.mavsdk = mavsdk = Mavsdk(config)
        result = mavsdk.add_any_connection(vehicle.url)
        if int(result) != 0:
            LOG.error("%s: cannot open %s: %r", vehicle.name, vehicle.url, result)
            return
        system = mavsdk.first_autopilot(timeout_s)
        if system is None or self._closed.is_set():
            LOG.error("%s: no autopilot on %s", vehicle.name, vehicle.url)
            return
        LOG.info("%s: autopilot on %s", vehicle.name, vehicle.url)
        vehicle.telemetry = telemetry = Telemetry(system)
        telemetry.subscribe_attitude_quaternion(lambda q, _ud: self._on_attitude(vehicle, q))
        if self.mode == "local":
            telemetry.subscribe_position_velocity_ned(
                lambda pv, _ud: self._on_local(vehicle, pv))
        else:
            telemetry.subscribe_position(lambda p, _ud: self._on_global(vehicle, p))

    def _on_attitude(self, vehicle: _Vehicle, q: Quaternion) -> None:
        value = np.array([q.w, q.x, q.y, q.z], float)
        if np.all(np.isfinite(value)) and np.linalg.norm(value) > 0.5:
            with vehicle.lock:
                vehicle.q_enu_flu = quat_ned_frd_to_enu_flu(value / np.linalg.norm(value))
                vehicle.stamp_s = time.time()

    def _on_local(self, vehicle: _Vehicle, pv: PositionVelocityNed) -> None:
        p = pv.position
        self._set_position(vehicle, ned_to_enu(np.array([p.north_m, p.east_m, p.down_m])))

    def _on_global(self, vehicle: _Vehicle, p: Position) -> None:
        fix = (float(p.latitude_deg), float(p.longitude_deg), float(p.absolute_altitude_m))
        if not all(math.isfinite(v) for v in fix):
            return
        with self._origin_lock:
            if self.origin is None:
                self.origin = fix
                LOG.info("ENU origin: the first fix, from %s: %.7f, %.7f, %.2f m",
                         vehicle.name, *fix)
        self._set_position(vehicle, geodetic_to_enu(*fix, self.origin))

    def _set_position(self, vehicle: _Vehicle, position: np.ndarray) -> None:
        if np.all(np.isfinite(position)):
            with vehicle.lock:
                vehicle.position = position
                vehicle.stamp_s = time.time()

    def next_frame(self) -> Frame | None:
        if self._closed.wait(self.poll_s):
            return None
        frame: Frame = {}
        for vehicle in self.vehicles:
            with vehicle.lock:
                if vehicle.position is None or vehicle.q_enu_flu is None:
                    continue
                frame[vehicle.name] = make_pose(vehicle.position, vehicle.q_enu_flu,
                                                vehicle.stamp_s)
        return frame

    def close(self) -> None:
        self._closed.set()

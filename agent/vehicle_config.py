"""A vehicle's agent configuration (deploy/vehicles/agent-<id>.toml), read by
`formation agent --config FILE` (and checked by `formation doctor --config FILE`).

Every field acts; a field left out keeps the agent's built-in value (NmpcConfig, RigidityConfig,
VehicleParams, the `formation agent` flag defaults). An unknown field, a wrong type or a value
out of range is a ConfigError naming the file, the dotted field and the reason (for an unknown
field: the allowed ones). docs/vehicles.md lists what each field sets.
"""

from __future__ import annotations

import math
import re
import tomllib
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from formation.errors import ConfigError
from formation.vehicle import VehicleParams

if TYPE_CHECKING:
    from agent.nmpc import NmpcConfig
    from agent.rigidity_controller import RigidityConfig

CONTROLLERS = ("mpc", "rigidity")
MAX_AGENT_ID = 9999
_SWARM_NAME = re.compile(r"^[A-Za-z0-9_-]{1,32}$")
_MAVSDK_URL = re.compile(r"^(serial|udpin|udpout|tcpin|tcpout)://\S+$")


@dataclass(frozen=True)
class ControllerSettings:
    """[controller]; None: the built-in value."""

    kind: str | None = None
    """mpc | rigidity (AgentCoreConfig.controller)."""
    rate_hz: float | None = None
    """Control loop rate; also the NMPC's control_period_s = 1 / rate_hz."""
    horizon_steps: int | None = None
    """NmpcConfig.horizon_steps (Np)."""
    step_s: float | None = None
    """The NMPC prediction step: NmpcConfig.horizon_s = horizon_steps * step_s."""
    sqp_iterations: int | None = None
    """NmpcConfig.sqp_iterations, real-time iterations per control step."""
    rigidity_gain: float | None = None
    """RigidityConfig.gain (k_c) of the rigidity baseline."""


@dataclass(frozen=True)
class Limits:
    """[limits]; None: the built-in value (VehicleParams, RigidityConfig)."""

    max_thrust: float | None = None
    """Collective thrust bound as a fraction of the rotors' peak thrust
    (VehicleParams.thrust_max_fraction; PX4's 0..1 thrust when MPC_THR_HOVER matches)."""
    min_thrust: float | None = None
    """Lower thrust bound, same fraction (VehicleParams.thrust_min_n / peak thrust)."""
    max_roll_pitch_rate_rad_s: float | None = None
    """VehicleParams.rates_xy_max_rad_s."""
    max_yaw_rate_rad_s: float | None = None
    """VehicleParams.rate_z_max_rad_s and RigidityConfig.max_yaw_rate_rad_s."""
    max_speed_m_s: float | None = None
    """RigidityConfig.max_speed_m_s, the rigidity baseline's velocity clamp."""
    max_tilt_rad: float | None = None
    """VehicleParams.tilt_max_rad, the velocity cascade's tilt limit (max_tilt_deg)."""


@dataclass(frozen=True)
class AgentConfig:
    """One vehicle's `formation agent` configuration."""

    id: int
    swarm: str | None = None
    mavsdk_url: str | None = None
    """serial:///dev/ttyAMA0:921600, udpin://0.0.0.0:14540 (the mavsdk vehicle only)."""
    zenoh_config: Path | None = None
    """JSON5, resolved against the TOML's directory."""
    takeoff_height_m: float | None = None
    """The mavsdk vehicle's take-off height."""
    controller: ControllerSettings = ControllerSettings()
    limits: Limits = Limits()
    source: Path | None = None

    def error(self, field: str, reason: str) -> ConfigError:
        return ConfigError(self.source, field, reason)


# --- applying it ---------------------------------------------------------------------------

def vehicle_params_with_limits(params: VehicleParams, limits: Limits,
                               source: Path | None = None) -> VehicleParams:
    """The [limits] that bound commands: thrust, rates, tilt."""
    peak = params.rotor_thrust_peak_n
    changes: dict[str, Any] = {}
    if limits.max_thrust is not None:
        changes["thrust_max_fraction"] = limits.max_thrust
    if limits.min_thrust is not None:
        changes["thrust_min_n"] = limits.min_thrust * peak
    if limits.max_roll_pitch_rate_rad_s is not None:
        changes["rates_xy_max_rad_s"] = limits.max_roll_pitch_rate_rad_s
    if limits.max_yaw_rate_rad_s is not None:
        changes["rate_z_max_rad_s"] = limits.max_yaw_rate_rad_s
    if limits.max_tilt_rad is not None:
        changes["tilt_max_rad"] = limits.max_tilt_rad
    bounded = replace(params, **changes)
    if bounded.thrust_min_n >= bounded.thrust_max_n:
        raise ConfigError(source, "limits.min_thrust", f"{bounded.thrust_min_n / peak:.3f} is "
                          f"not below the thrust bound {bounded.thrust_max_fraction:.3f}")
    return bounded


def nmpc_config_with(base: NmpcConfig, controller: ControllerSettings) -> NmpcConfig:
    """[controller]'s NMPC fields on top of `base`."""
    steps = base.horizon_steps if controller.horizon_steps is None else controller.horizon_steps
    step_s = base.horizon_s / base.horizon_steps if controller.step_s is None \
        else controller.step_s
    iterations = base.sqp_iterations if controller.sqp_iterations is None \
        else controller.sqp_iterations
    return replace(base, horizon_steps=steps, horizon_s=steps * step_s,
                   sqp_iterations=iterations)


def rigidity_config_with(base: RigidityConfig, controller: ControllerSettings,
                         limits: Limits) -> RigidityConfig:
    changes: dict[str, Any] = {}
    if controller.rigidity_gain is not None:
        changes["gain"] = controller.rigidity_gain
    if limits.max_speed_m_s is not None:
        changes["max_speed_m_s"] = limits.max_speed_m_s
    if limits.max_yaw_rate_rad_s is not None:
        changes["max_yaw_rate_rad_s"] = limits.max_yaw_rate_rad_s
    return replace(base, **changes)


# --- reading it ----------------------------------------------------------------------------

class _Fields:
    """Reads typed fields from one TOML table, raising ConfigError(path, dotted.field, ...)."""

    def __init__(self, path: Path, table: dict[str, Any], prefix: str = "") -> None:
        self.path, self.table, self.prefix = path, table, prefix
        self.used: set[str] = set()

    def error(self, key: str, reason: str) -> ConfigError:
        return ConfigError(self.path, self.prefix + key, reason)

    def raw(self, key: str, default: Any = ...) -> Any:
        self.used.add(key)
        if key not in self.table:
            if default is ...:
                raise self.error(key, "missing")
            return default
        return self.table[key]

    def number(self, key: str, *, low: float | None = None, high: float | None = None,
               strict_low: bool = False) -> float | None:
        value = self.raw(key, None)
        if value is None:
            return None
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise self.error(key, f"expected a number, got {value!r}")
        if not math.isfinite(value):
            raise self.error(key, f"must be finite, got {value}")
        if low is not None and (value <= low if strict_low else value < low):
            raise self.error(key, f"must be {'>' if strict_low else '>='} {low}, got {value}")
        if high is not None and value > high:
            raise self.error(key, f"must be <= {high}, got {value}")
        return float(value)

    def integer(self, key: str, default: Any = None, *, low: int = 0) -> int | None:
        value = self.raw(key, default)
        if value is None:
            return None
        if isinstance(value, bool) or not isinstance(value, int):
            raise self.error(key, f"expected an integer, got {value!r}")
        if value < low:
            raise self.error(key, f"must be >= {low}, got {value}")
        return value

    def string(self, key: str) -> str | None:
        value = self.raw(key, None)
        if value is not None and (not isinstance(value, str) or not value):
            raise self.error(key, f"expected a non-empty string, got {value!r}")
        return value

    def sub(self, key: str) -> _Fields:
        value = self.raw(key, {})
        if not isinstance(value, dict):
            raise self.error(key, "expected a table")
        return _Fields(self.path, value, f"{self.prefix}{key}.")

    def no_extras(self) -> None:
        for key in self.table:
            if key not in self.used:
                allowed = ", ".join(sorted(self.prefix + k for k in self.used))
                raise self.error(key, f"unknown field (allowed: {allowed})")


def load_agent_config(path: str | Path) -> AgentConfig:
    """Read and validate an agent TOML; every problem is a ConfigError naming file and field."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except OSError as exc:
        raise ConfigError(path, "<file>", f"cannot read: {exc.strerror or exc}") from None
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(path, "<toml>", str(exc)) from None
    top = _Fields(path, data)
    agent_id = top.integer("id", ...)
    assert agent_id is not None
    if agent_id > MAX_AGENT_ID:
        raise top.error("id", f"must be <= {MAX_AGENT_ID} (a key chunk), got {agent_id}")
    config = AgentConfig(
        id=agent_id, swarm=_swarm(top), mavsdk_url=_mavsdk_url(top),
        zenoh_config=_zenoh_path(top, path.parent),
        takeoff_height_m=top.number("takeoff_height_m", low=0.2, high=10.0),
        controller=_controller(top.sub("controller")), limits=_limits(top.sub("limits")),
        source=path)
    top.no_extras()
    return config


def _swarm(top: _Fields) -> str | None:
    swarm = top.string("swarm")
    if swarm is not None and not _SWARM_NAME.match(swarm):
        raise top.error("swarm", "must match [A-Za-z0-9_-]{1,32} (a key chunk), "
                        f"got {swarm!r}")
    return swarm


def _mavsdk_url(top: _Fields) -> str | None:
    url = top.string("mavsdk_url")
    if url is not None and not _MAVSDK_URL.match(url):
        raise top.error("mavsdk_url", "expected serial://, udpin://, udpout://, tcpin:// or "
                        f"tcpout:// followed by an address, got {url!r}")
    return url


def _zenoh_path(top: _Fields, base: Path) -> Path | None:
    value = top.raw("zenoh_config", None)
    if value is None:
        return None
    if not isinstance(value, str) or not value:
        raise top.error("zenoh_config", f"expected a path string, got {value!r}")
    return Path(value) if Path(value).is_absolute() else base / value


def _controller(f: _Fields) -> ControllerSettings:
    kind = f.string("kind")
    if kind is not None and kind not in CONTROLLERS:
        raise f.error("kind", f"expected one of {', '.join(CONTROLLERS)}, got {kind!r}")
    settings = ControllerSettings(
        kind=kind,
        rate_hz=f.number("rate_hz", low=1.0, high=500.0),
        horizon_steps=f.integer("horizon_steps", low=1),
        step_s=f.number("step_s", low=0.0, high=1.0, strict_low=True),
        sqp_iterations=f.integer("sqp_iterations", low=1),
        rigidity_gain=f.number("rigidity_gain", low=0.0, strict_low=True),
    )
    f.no_extras()
    return settings


def _limits(f: _Fields) -> Limits:
    max_thrust = f.number("max_thrust", low=0.0, high=1.0, strict_low=True)
    tilt_deg = f.number("max_tilt_deg", low=0.0, high=80.0, strict_low=True)
    limits = Limits(
        max_thrust=max_thrust,
        min_thrust=f.number("min_thrust", low=0.0, high=max_thrust or 1.0),
        max_roll_pitch_rate_rad_s=f.number("max_roll_pitch_rate_rad_s", low=0.0, high=20.0,
                                           strict_low=True),
        max_yaw_rate_rad_s=f.number("max_yaw_rate_rad_s", low=0.0, high=10.0,
                                    strict_low=True),
        max_speed_m_s=f.number("max_speed_m_s", low=0.0, high=20.0, strict_low=True),
        max_tilt_rad=None if tilt_deg is None else math.radians(tilt_deg),
    )
    f.no_extras()
    return limits

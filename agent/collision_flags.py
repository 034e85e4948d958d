"""The collision-avoidance switches shared by `formation fly / montecarlo / agent` (no CasADi
import: the rigidity agent does not load the NMPC)."""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from formation.vehicle import DEFAULT_TILT_MAX_DEG

DEFAULT_MIN_DISTANCE_M = 0.6
"""NmpcConfig.min_distance_m's default: d_min, centre to centre."""
COLLISION_AVOIDANCE_HELP = (
    "on: the NMPC keeps --min-distance from every neighbour's predicted position at each "
    "node (soft constraint, L1-penalised slack; docs/math.md); off (default): the paper's "
    "problem.")
DEFAULT_FOV_DEG = 90.0
"""NmpcConfig.fov_deg's default (used only with the field-of-view constraint on)."""
MIN_DISTANCE_HELP = "Collision avoidance's minimum centre distance d_min (m)."
DEFAULT_COLLISION_PENALTY = 3000.0
"""NmpcConfig.collision_penalty's default: the L1 cost per metre of separation slack and
node (1000 before session 11; docs/results.md section 5, sixth pass, says why 3000)."""
COLLISION_PENALTY_HELP = (
    "Collision avoidance's L1 penalty per metre of separation slack and node (default 3000; "
    "1000 flies the campaigns of docs/results.md section 5 before its sixth pass). Above "
    "the tilt bound's 1000 the optimum gives up tilt before separation; 1e4 makes the "
    "native step fall back more often (docs/math.md item 17).")


def parse_collision_flags(switch: str, min_distance_m: float) -> tuple[bool, float]:
    """(on, d_min) from --collision-avoidance on|off and --min-distance; raises ValueError."""
    if switch not in ("on", "off"):
        raise ValueError(f"--collision-avoidance must be on or off, got {switch!r}")
    if not (math.isfinite(min_distance_m) and min_distance_m > 0):
        raise ValueError(f"--min-distance must be > 0, got {min_distance_m!r}")
    return switch == "on", float(min_distance_m)


def parse_collision_penalty(penalty: float) -> float:
    """--collision-penalty: finite and > 0; raises ValueError."""
    if not (math.isfinite(penalty) and penalty > 0):
        raise ValueError(f"--collision-penalty must be > 0, got {penalty!r}")
    return float(penalty)


FOV_DEG_HELP = ("Camera field of view (full cone about body +x, deg): a neighbour outside it "
                "gives no bearing. Default: none (360 deg).")
FOV_CONSTRAINT_HELP = (
    "on: the NMPC keeps every measured neighbour's predicted bearing inside the --fov-deg "
    "cone at each node (soft constraint, L1-penalised slack; docs/math.md); off (default).")


def parse_fov_flags(switch: str, fov_deg: float | None) -> tuple[bool, float | None]:
    """(on, fov) from --fov-constraint on|off and --fov-deg; raises ValueError."""
    if switch not in ("on", "off"):
        raise ValueError(f"--fov-constraint must be on or off, got {switch!r}")
    if fov_deg is not None and not (math.isfinite(fov_deg) and 0 < fov_deg < 360):
        raise ValueError(f"--fov-deg must be in (0, 360), got {fov_deg!r}")
    if switch == "on" and fov_deg is None:
        raise ValueError("--fov-constraint on needs --fov-deg")
    return switch == "on", fov_deg


TILT_LIMIT_HELP = (
    "The NMPC keeps the predicted tilt (body z from vertical) below this many degrees at each "
    "node (soft constraint, L1-penalised slack; docs/math.md). Default: 35, the vehicle's "
    "tilt limit. off: the paper's problem (the NMPC then banks to 65 deg median from random "
    "starts; docs/results.md).")


def parse_tilt_limit(text: str | None) -> float | None:
    """--tilt-limit-deg: None (not given) is the default bound, "off" none, else degrees in
    (0, 90); raises ValueError."""
    if text is None:
        return DEFAULT_TILT_MAX_DEG
    if text.strip().lower() == "off":
        return None
    try:
        limit = float(text)
    except ValueError:
        raise ValueError(f"--tilt-limit-deg must be degrees or off, got {text!r}") from None
    if not (math.isfinite(limit) and 0 < limit < 90):
        raise ValueError(f"--tilt-limit-deg must be in (0, 90) or off, got {text!r}")
    return limit


@dataclass(frozen=True)
class SoftConstraintFlags:
    """The soft-constraint switches of a command line, checked; `nmpc_changes` for
    NmpcConfig."""

    collision_avoidance: bool = False
    min_distance_m: float = DEFAULT_MIN_DISTANCE_M
    fov_constraint: bool = False
    fov_deg: float | None = None
    """The camera's cone (None: no camera, 360 deg)."""
    tilt_limit_deg: float | None = DEFAULT_TILT_MAX_DEG
    """The NMPC's soft tilt bound (None: none)."""
    collision_penalty: float = DEFAULT_COLLISION_PENALTY
    """The separation slack's L1 penalty (used with collision_avoidance)."""

    @classmethod
    def parse(cls, collision_avoidance: str, min_distance_m: float, fov_constraint: str,
              fov_deg: float | None, tilt_limit_deg: float | None = DEFAULT_TILT_MAX_DEG,
              collision_penalty: float = DEFAULT_COLLISION_PENALTY) -> SoftConstraintFlags:
        """From --collision-avoidance, --min-distance, --fov-constraint, --fov-deg, the
        tilt bound (parse_tilt_limit's) and --collision-penalty; raises ValueError."""
        avoidance, d_min = parse_collision_flags(collision_avoidance, min_distance_m)
        fov_on, fov = parse_fov_flags(fov_constraint, fov_deg)
        return cls(avoidance, d_min, fov_on, fov, tilt_limit_deg,
                   parse_collision_penalty(collision_penalty))

    def nmpc_changes(self) -> dict[str, Any]:
        """NmpcConfig fields (dataclasses.replace keywords)."""
        return {"collision_avoidance": self.collision_avoidance,
                "min_distance_m": self.min_distance_m, "fov_constraint": self.fov_constraint,
                "fov_deg": DEFAULT_FOV_DEG if self.fov_deg is None else self.fov_deg,
                "tilt_limit_deg": self.tilt_limit_deg,
                "collision_penalty": self.collision_penalty}


def typer_options(camera_note: str) -> dict[str, Any]:
    """The six typer options (defaults for `def cmd(collision_avoidance=..., ...)`), one
    definition for every command that has them; `camera_note` ends --fov-deg's help."""
    import typer

    return {
        "collision_avoidance": typer.Option("off", help=COLLISION_AVOIDANCE_HELP),
        "min_distance": typer.Option(DEFAULT_MIN_DISTANCE_M, help=MIN_DISTANCE_HELP),
        "fov_deg": typer.Option(None, help=f"{FOV_DEG_HELP} {camera_note}"),
        "fov_constraint": typer.Option("off", help=FOV_CONSTRAINT_HELP),
        "tilt_limit_deg": typer.Option(None, help=TILT_LIMIT_HELP),
        "collision_penalty": typer.Option(DEFAULT_COLLISION_PENALTY,
                                          help=COLLISION_PENALTY_HELP),
    }


# ---- the separation's neighbour prediction (issue 19, second pass) ------------------------
NEIGHBOUR_PLANS_HELP = (
    "on: collision avoidance predicts each neighbour with the plan it publishes "
    "(agent/<id>/trajectory, brought to the solve time) instead of the paper's (15); "
    "off (default).")
D_HAT_SOURCE_HELP = (
    "The NMPC's neighbour distance d_hat. desired (default): the edge's desired distance at "
    "the measured scale; shape: the distance in the formation's current shape, "
    "reconstructed from every agent's published bearings at the measured scale (the agent "
    "then subscribes to every agent's bearings; docs/math.md item 17 (d)).")
D_HAT_SOURCES_REALTIME = ("desired", "shape")
"""`formation agent --d-hat-source`'s choices (a process has no true ranges)."""
D_HAT_SOURCES_LOCKSTEP = ("desired", "measured", "shape")
"""`formation fly / montecarlo --d-hat`'s choices (CampaignConfig.d_hat,
FlightSetup.with_prediction)."""
D_HAT_LOCKSTEP_HELP = (
    "The NMPC's neighbour distance d_hat. desired (default): the edge's desired distance at "
    "the measured scale; measured: every agent gets its true ranges (as from a ranging "
    "sensor or the mocap); shape: the formation's shape reconstructed from every agent's "
    "bearings, at the measured scale (docs/math.md item 17 (d)).")


def parse_d_hat_source(value: str, flag: str, sources: tuple[str, ...]) -> str:
    """A d_hat source among `sources`; raises ValueError naming the flag."""
    if value not in sources:
        raise ValueError(f"{flag} must be one of {sources}, got {value!r}")
    return value


def lockstep_prediction_options() -> dict[str, Any]:
    """--d-hat and --neighbour-plans (defaults for `def cmd(d_hat=..., neighbour_plans=...)`),
    one definition for `formation fly` and `formation montecarlo`."""
    import typer

    return {"d_hat": typer.Option("desired", help=D_HAT_LOCKSTEP_HELP),
            "neighbour_plans": typer.Option("off", help=NEIGHBOUR_PLANS_HELP)}


FOV_SEARCH_HELP = (
    "With a camera and --fov-constraint on: what the NMPC does about a neighbour it does "
    "not see. off (default): nothing (the constraint holds only measured ones); predicted: "
    "the neighbour's predicted bearing (from its own measurement of this agent, the shape "
    "estimate, or this agent's last bearing of it, up to 1 s old) is kept in the cone too, "
    "which turns the camera toward it; desired: predicted, else its desired bearing "
    "(docs/math.md item 18).")
FOV_SEARCHES = ("off", "predicted", "desired")
"""The --fov-search choices (agent.modes.FovSearch's values)."""


def parse_fov_search(value: str) -> str:
    """--fov-search's value among FOV_SEARCHES; raises ValueError."""
    if value not in FOV_SEARCHES:
        raise ValueError(f"--fov-search must be one of {FOV_SEARCHES}, got {value!r}")
    return value


CAMERA_DETECTIONS_HELP = (
    "With --fov-deg: on: each camera also reports every vehicle inside its cone (not only "
    "its out-neighbours) with a range from the vehicle's apparent size (10 % noise), and "
    "each agent shares its ranges: a detected or detecting neighbour's d_hat is that range, "
    "and with --collision-avoidance on a detected vehicle in no slot is kept at --min-distance "
    "too (docs/math.md item 21); off (default): bearings of out-neighbours only.")


def camera_detections_option() -> Any:
    """--camera-detections (the default for `def cmd(camera_detections=...)`), one definition
    for `formation fly / montecarlo`."""
    import typer

    return typer.Option("off", help=CAMERA_DETECTIONS_HELP)


def fov_search_option() -> Any:
    """--fov-search (the default for `def cmd(fov_search=...)`), one definition for
    `formation fly / montecarlo / agent`."""
    import typer

    return typer.Option("off", help=FOV_SEARCH_HELP)


def parse_on_off(value: str, flag: str) -> bool:
    """on/off of a switch; raises ValueError naming the flag."""
    if value not in ("on", "off"):
        raise ValueError(f"{flag} must be on or off, got {value!r}")
    return value == "on"

"""The simulator's vehicle modes: how each simulated vehicle is commanded, and PX4's modes.

CommandMode is a StrEnum (its values are what a report or a log shows); Px4Mode's values are
PX4's (main, sub) custom-mode pair, as MAVLink carries it.
"""

from __future__ import annotations

import enum
from enum import StrEnum


class CommandMode(StrEnum):
    """The command a vehicle of SimulatedSwarm holds until it is replaced (simulator/world.py)."""

    THRUST_RATES = "thrust_rates"
    """ThrustRates -> the PX4-like rate loop."""
    VELOCITY = "velocity"
    """VelocityYawRate (yaw-frame velocity) -> the velocity cascade."""
    FAILSAFE = "failsafe"
    """The cascade levelling, stopping and descending slowly; rotors at minimum on the ground."""


class VelocityLoop(StrEnum):
    """Which inner loop flies a vehicle's VELOCITY commands (SimulatedSwarm's velocity_loop)."""

    PROJECT = "project"
    """formation/cascade.py into the PX4-like rate loop (simulator/rate_control.py)."""
    AUTHORS = "authors"
    """The authors' droneControl.m mode 2 with the helpers of their last commit, 4f4d891
    (simulator/authors_loop.py): moments to the mixer, no rate loop; THRUST_RATES commands
    through their mode 5 (moments = 0.5 (omega_d - omega)), also straight to the mixer."""
    AUTHORS_784AA3C = "authors-784aa3c"
    """The same with the helpers droneControl.m was written against (commit 784aa3c)."""

    @property
    def helpers(self) -> str:
        """The authors' helper version (simulator.authors_loop.HELPERS); '' for PROJECT."""
        return {"authors": "4f4d891", "authors-784aa3c": "784aa3c"}.get(self.value, "")


class Px4Mode(enum.Enum):
    """(main mode, sub mode) of PX4's custom_mode."""

    MANUAL = (1, 0)
    ALTCTL = (2, 0)
    POSCTL = (3, 0)
    READY = (4, 1)
    TAKEOFF = (4, 2)
    HOLD = (4, 3)
    MISSION = (4, 4)
    RTL = (4, 5)
    LAND = (4, 6)
    ACRO = (5, 0)
    OFFBOARD = (6, 0)
    STABILIZED = (7, 0)

    @property
    def custom_mode(self) -> int:
        main, sub = self.value
        return main << 16 | sub << 24

    @classmethod
    def from_main_sub(cls, main: int, sub: int) -> Px4Mode | None:
        for mode in cls:
            if mode.value == (main, sub) or (mode.value[0] == main and main != 4):
                return mode
        return None

    @classmethod
    def from_custom_mode(cls, custom_mode: int) -> Px4Mode | None:
        return cls.from_main_sub((custom_mode >> 16) & 0xFF, (custom_mode >> 24) & 0xFF)


SUPPORTED_MODES = frozenset({Px4Mode.POSCTL, Px4Mode.ALTCTL, Px4Mode.TAKEOFF, Px4Mode.HOLD,
                             Px4Mode.LAND, Px4Mode.OFFBOARD})
"""Modes a DO_SET_MODE may request; the others are answered UNSUPPORTED."""

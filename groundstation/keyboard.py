"""Terminal keyboard fallback for the pilot input.

Keys: w/s vx +/-, a/d vy +/-, r/f vz +/-, q/e yaw rate +/-, z/x scale rate -/+, c zero all
axes; t takeoff, g start, h hold, l land, n/p next/previous formation, space emergency stop.

A terminal sends no key-up, so each press steps its axis by `step_fraction` of the axis limit
(held keys auto-repeat); values persist until the opposite key, 'c', or an emergency stop
zeroes them. When stdin is not a tty, nothing is read and `connected` is False.
"""

from __future__ import annotations

import os
import re
import select
import sys
from dataclasses import dataclass, field
from typing import TextIO

from groundstation.input_mapping import (
    AXES,
    DEFAULT_LIMITS,
    EMERGENCY_STOP,
    InputSample,
    motion_from_values,
    order_events,
)

AXIS_KEYS: dict[str, tuple[str, float]] = {
    "w": ("vx", 1.0), "s": ("vx", -1.0),
    "a": ("vy", 1.0), "d": ("vy", -1.0),
    "r": ("vz", 1.0), "f": ("vz", -1.0),
    "q": ("yaw_rate", 1.0), "e": ("yaw_rate", -1.0),
    "x": ("scale_rate", 1.0), "z": ("scale_rate", -1.0),
}
"""Key -> (axis, direction). ENU: +vy is to the left of a pilot facing +x."""
EVENT_KEYS: dict[str, str] = {
    "t": "takeoff", "g": "start", "h": "hold", "l": "land",
    "n": "next_formation", "p": "previous_formation", " ": EMERGENCY_STOP,
}
ZERO_KEY = "c"
_ESCAPE_SEQUENCE = re.compile(r"\x1b(\[[0-9;?]*[ -/]*[@-~]|O.|.)?")


def strip_escape_sequences(text: str) -> str:
    """Drop arrow keys and other escape sequences, so their letters do not steer."""
    return _ESCAPE_SEQUENCE.sub("", text)


@dataclass(frozen=True)
class KeyAction:
    """What one key does: step an axis (axis, direction), fire an event, or zero the axes."""

    axis: str | None = None
    direction: float = 0.0
    event: str | None = None
    zero: bool = False


def key_to_action(key: str) -> KeyAction | None:
    """Pure key -> action mapping (case-insensitive); None for an unbound key."""
    if key == " ":
        return KeyAction(event=EMERGENCY_STOP)
    key = key.lower()
    if key in AXIS_KEYS:
        axis, direction = AXIS_KEYS[key]
        return KeyAction(axis=axis, direction=direction)
    if key in EVENT_KEYS:
        return KeyAction(event=EVENT_KEYS[key])
    if key == ZERO_KEY:
        return KeyAction(zero=True)
    return None


@dataclass
class KeyboardState:
    """Pure state of the keyboard pilot: axis values in mapping units (m/s, deg/s)."""

    limits: dict[str, float] = field(default_factory=lambda: dict(DEFAULT_LIMITS))
    step_fraction: float = 0.2
    values: dict[str, float] = field(default_factory=lambda: dict.fromkeys(AXES, 0.0))

    def apply(self, keys: str) -> list[str]:
        """Apply a string of pressed keys; returns the fired events (e-stop first)."""
        events: list[str] = []
        for key in keys:
            action = key_to_action(key)
            if action is None:
                continue
            if action.event is not None:
                events.append(action.event)
            if action.zero or action.event == EMERGENCY_STOP:
                self.values = dict.fromkeys(AXES, 0.0)
            if action.axis is not None:
                limit = self.limits[action.axis]
                value = self.values[action.axis] + action.direction * self.step_fraction * limit
                self.values[action.axis] = round(max(-limit, min(limit, value)), 9)
        return order_events(events)


class KeyboardInput:
    """Non-blocking terminal reader (cbreak mode, so Ctrl-C still interrupts).

    Use as a context manager so the terminal settings are restored on exit.
    """

    def __init__(self, state: KeyboardState | None = None, stream: TextIO | None = None) -> None:
        self.state = state or KeyboardState()
        self._stream = stream if stream is not None else sys.stdin
        self._saved: list | None = None
        try:
            self._fd: int | None = self._stream.fileno()
            self.is_tty = os.isatty(self._fd)
        except (AttributeError, OSError, ValueError):
            self._fd, self.is_tty = None, False

    def __enter__(self) -> KeyboardInput:
        if self.is_tty and self._fd is not None:
            import termios
            import tty
            self._saved = termios.tcgetattr(self._fd)
            tty.setcbreak(self._fd)
        return self

    def __exit__(self, *exc: object) -> None:
        if self._saved is not None and self._fd is not None:
            import termios
            termios.tcsetattr(self._fd, termios.TCSADRAIN, self._saved)
            self._saved = None

    def read_keys(self) -> str:
        """All keys pressed since the last call, without blocking ('' when not a tty)."""
        if not self.is_tty or self._fd is None:
            return ""
        chunks = []
        while select.select([self._fd], [], [], 0.0)[0]:
            data = os.read(self._fd, 64)
            if not data:
                break
            chunks.append(data.decode("utf-8", "ignore"))
        return strip_escape_sequences("".join(chunks))

    def poll(self) -> InputSample:
        events = self.state.apply(self.read_keys())
        return InputSample(motion_from_values(self.state.values), events, connected=self.is_tty)

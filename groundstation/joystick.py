"""pygame (SDL2) joystick reader, and an SDL virtual joystick for tests and demos.

`JoystickInput(mapping).poll()` drains pygame's event queue (call it from the one thread that
owns pygame, at the 50 Hz input rate): button presses become action events, the current
axes become M_d through `axes_to_motion`. It uses the first joystick present; when that one
is removed, the next present one takes over, and with none M_d is zero and `connected` is
False until a joystick is added again.

Headless: the defaults SDL_VIDEODRIVER=dummy and SDL_JOYSTICK_ALLOW_BACKGROUND_EVENTS=1 are
set (unless already set) before pygame initialises, so no window or focus is needed.
"""

from __future__ import annotations

import ctypes
import os
from pathlib import Path

from formation.trivial import TrivialMotion
from groundstation.input_mapping import (
    EMERGENCY_STOP,
    InputMapping,
    InputSample,
    axes_to_motion,
    order_events,
)

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
os.environ.setdefault("SDL_JOYSTICK_ALLOW_BACKGROUND_EVENTS", "1")
os.environ.setdefault("PYGAME_HIDE_SUPPORT_PROMPT", "1")

import pygame  # noqa: E402  (after the SDL environment defaults)


def init_pygame() -> None:
    """Initialise the pygame parts the joystick needs (events need the video subsystem)."""
    if not pygame.display.get_init():
        pygame.display.init()
    if not pygame.joystick.get_init():
        pygame.joystick.init()


class JoystickInput:
    """Reads one SDL joystick through pygame and maps it with an InputMapping."""

    def __init__(self, mapping: InputMapping) -> None:
        self.mapping = mapping
        init_pygame()
        self._joystick: pygame.joystick.JoystickType | None = None
        if pygame.joystick.get_count() > 0:
            self._open(0)

    @property
    def connected(self) -> bool:
        return self._joystick is not None

    @property
    def name(self) -> str | None:
        return self._joystick.get_name() if self._joystick is not None else None

    def _open(self, device_index: int) -> None:
        joystick = pygame.joystick.Joystick(device_index)
        joystick.init()
        self._joystick = joystick

    def poll(self) -> InputSample:
        """Drain pending events; M_d from the current axes (zero when disconnected)."""
        events: list[str] = []
        for event in pygame.event.get():
            if event.type == pygame.JOYDEVICEADDED and self._joystick is None:
                self._open(event.device_index)
            elif event.type == pygame.JOYDEVICEREMOVED and self._joystick is not None \
                    and event.instance_id == self._joystick.get_instance_id():
                self._joystick = None
            elif event.type == pygame.JOYBUTTONDOWN and self._joystick is not None \
                    and event.instance_id == self._joystick.get_instance_id():
                events.extend(self.mapping.actions_for_button(event.button))
        if self._joystick is None and pygame.joystick.get_count() > 0:
            self._open(0)   # another joystick still plugged in takes over
        if self._joystick is None:
            return InputSample(TrivialMotion(), order_events(events), connected=False)
        joystick = self._joystick
        if self._estop_held(joystick):
            return InputSample(TrivialMotion(), order_events(events), connected=True)
        raw = [joystick.get_axis(i) for i in range(joystick.get_numaxes())]
        return InputSample(axes_to_motion(self.mapping, raw), order_events(events), True)

    def _estop_held(self, joystick: pygame.joystick.JoystickType) -> bool:
        button = self.mapping.buttons.get(EMERGENCY_STOP)
        return button is not None and button < joystick.get_numbuttons() \
            and bool(joystick.get_button(button))


def sdl_library_path() -> Path:
    """The libSDL2 bundled in the pygame wheel (pygame.libs/), the copy pygame itself uses."""
    libs = Path(pygame.__file__).resolve().parent.parent / "pygame.libs"
    found = sorted(libs.glob("libSDL2-2*.so*"))
    if not found:
        raise FileNotFoundError(f"no libSDL2 in {libs}; is pygame installed from a wheel?")
    return found[0]


def _load_sdl() -> ctypes.CDLL:
    sdl = ctypes.CDLL(str(sdl_library_path()))
    sdl.SDL_JoystickAttachVirtual.argtypes = [ctypes.c_int] * 4
    sdl.SDL_JoystickAttachVirtual.restype = ctypes.c_int
    sdl.SDL_JoystickOpen.argtypes = [ctypes.c_int]
    sdl.SDL_JoystickOpen.restype = ctypes.c_void_p
    sdl.SDL_JoystickClose.argtypes = [ctypes.c_void_p]
    sdl.SDL_JoystickSetVirtualAxis.argtypes = [ctypes.c_void_p, ctypes.c_int, ctypes.c_int16]
    sdl.SDL_JoystickSetVirtualButton.argtypes = [ctypes.c_void_p, ctypes.c_int, ctypes.c_uint8]
    sdl.SDL_JoystickSetVirtualHat.argtypes = [ctypes.c_void_p, ctypes.c_int, ctypes.c_uint8]
    for name in ("SDL_JoystickSetVirtualAxis", "SDL_JoystickSetVirtualButton",
                 "SDL_JoystickSetVirtualHat", "SDL_JoystickDetachVirtual"):
        getattr(sdl, name).restype = ctypes.c_int
    sdl.SDL_JoystickDetachVirtual.argtypes = [ctypes.c_int]
    sdl.SDL_GetError.restype = ctypes.c_char_p
    return sdl


class VirtualJoystick:
    """An SDL virtual joystick (SDL_JoystickAttachVirtual) that pygame sees as a real one.

    Values set here take effect on the next pygame.event.pump() / event.get(); axes are
    given in [-1, 1] and read back by pygame as raw/32768.
    """

    SDL_JOYSTICK_TYPE_GAMECONTROLLER = 1

    def __init__(self, axes: int = 6, buttons: int = 12, hats: int = 0) -> None:
        self.axes, self.buttons, self.hats = axes, buttons, hats
        self._sdl = _load_sdl()
        self._handle: int | None = None
        self.device_index: int | None = None

    def attach(self) -> int:
        """Attach and open the device; returns its SDL device index."""
        init_pygame()
        index = self._sdl.SDL_JoystickAttachVirtual(
            self.SDL_JOYSTICK_TYPE_GAMECONTROLLER, self.axes, self.buttons, self.hats)
        if index < 0:
            raise RuntimeError(f"SDL_JoystickAttachVirtual: {self._sdl.SDL_GetError()!r}")
        handle = self._sdl.SDL_JoystickOpen(index)
        if not handle:
            raise RuntimeError(f"SDL_JoystickOpen: {self._sdl.SDL_GetError()!r}")
        self.device_index, self._handle = index, handle
        return index

    def _require_handle(self) -> int:
        if self._handle is None:
            raise RuntimeError("virtual joystick is not attached")
        return self._handle

    def set_axis(self, axis: int, value: float) -> None:
        """Stick position in [-1, 1]."""
        raw = int(round(max(-1.0, min(1.0, value)) * 32767))
        if self._sdl.SDL_JoystickSetVirtualAxis(self._require_handle(), axis, raw) < 0:
            raise RuntimeError(f"SDL_JoystickSetVirtualAxis: {self._sdl.SDL_GetError()!r}")

    def set_button(self, button: int, pressed: bool) -> None:
        if self._sdl.SDL_JoystickSetVirtualButton(self._require_handle(), button,
                                                  int(pressed)) < 0:
            raise RuntimeError(f"SDL_JoystickSetVirtualButton: {self._sdl.SDL_GetError()!r}")

    def detach(self) -> None:
        """Close and detach; pygame then sees JOYDEVICEREMOVED."""
        if self._handle is None:
            return
        self._sdl.SDL_JoystickClose(self._handle)
        self._sdl.SDL_JoystickDetachVirtual(self.device_index)
        self._handle = self.device_index = None

"""Building the pilot input a `formation gs --input ...` asks for (files are validated first)."""

from __future__ import annotations

from pathlib import Path

from formation.errors import ConfigError
from groundstation.input_mapping import InputSample, default_mapping_path, load_mapping
from groundstation.pilot import PilotInput, no_input
from groundstation.script_input import ScriptInput, load_script

INPUT_KINDS = ("joystick", "keyboard", "script", "none")


def check_input_files(kind: str, mapping: Path | None, script: Path | None) -> None:
    """Validate the options before any process is touched (ConfigError names the field)."""
    if kind not in INPUT_KINDS:
        raise ConfigError("formation gs", "--input", f"expected one of {', '.join(INPUT_KINDS)}, "
                          f"got {kind!r}")
    if kind == "script" and script is None:
        raise ConfigError("formation gs", "--script", "missing: --input script needs --script FILE")
    if script is not None:
        load_script(script)
    if mapping is not None or kind == "joystick":
        load_mapping(mapping or default_mapping_path())


def joystick_input(mapping: Path | None) -> PilotInput:
    from groundstation.joystick import JoystickInput

    reader = JoystickInput(load_mapping(mapping or default_mapping_path()))
    return PilotInput("joystick", lambda _t: reader.poll(), reports_connection=True)


def keyboard_input() -> PilotInput:
    from groundstation.keyboard import KeyboardInput

    reader = KeyboardInput()
    reader.__enter__()
    return PilotInput("keyboard", lambda _t: reader.poll(), close=lambda: reader.__exit__())


def script_input(script: ScriptInput) -> PilotInput:
    return PilotInput("script", script.sample)


def make_input(kind: str, mapping: Path | None = None, script: Path | None = None
               ) -> PilotInput:
    check_input_files(kind, mapping, script)
    if kind == "joystick":
        return joystick_input(mapping)
    if kind == "keyboard":
        return keyboard_input()
    if kind == "script":
        assert script is not None
        return script_input(load_script(script))
    return no_input()


def constant_input(sample: InputSample) -> PilotInput:
    """A fixed input (tests, demos)."""
    return PilotInput("constant", lambda _t: sample)

"""Every shipped deploy/ config loads and validates; the systemd units and the vehicle files
match the real CLI (subcommands and flags); agent-config maps a vehicle file to a command.

Zenoh JSON5, vehicle TOMLs and `systemd-analyze verify` are in tests/test_deploy.py."""

from __future__ import annotations

import re
import shlex
import subprocess
from functools import cache
from pathlib import Path

import pytest

from formation.rigidity import rigidity_report
from formation.spec import load_formation
from groundstation.autopilot import load_arena
from groundstation.input_mapping import load_mapping
from groundstation.sequence import load_sequence
from launcher.agent_config import agent_arguments
from launcher.deploy_config import load_agent_config
from tests.conftest import REPO

DEPLOY = REPO / "deploy"
FORMATION_BIN = str(REPO / ".venv" / "bin" / "formation")
FORMATIONS = sorted((DEPLOY / "formations").glob("*.toml"))
SEQUENCES = sorted((DEPLOY / "sequences").glob("*.toml"))
UNITS = sorted((DEPLOY / "systemd").glob("*.service"))


@cache
def flags_of(subcommand: str) -> frozenset[str]:
    out = subprocess.run([FORMATION_BIN, *subcommand.split(), "--help"], capture_output=True,
                         text=True, timeout=60, env={"COLUMNS": "200", "PATH": ""})
    assert out.returncode == 0, f"formation {subcommand} --help failed: {out.stderr}"
    return frozenset(re.findall(r"--[a-z][a-z0-9-]*", out.stdout))


def test_every_toml_under_deploy_is_covered() -> None:
    covered = set(FORMATIONS) | set(SEQUENCES) | set((DEPLOY / "vehicles").glob("*.toml")) | {
        DEPLOY / "groundstation" / "arena-default.toml",
        DEPLOY / "groundstation" / "joystick-default.toml"}
    assert set(DEPLOY.rglob("*.toml")) == covered


@pytest.mark.parametrize("path", FORMATIONS, ids=lambda p: p.stem)
def test_shipped_formation_loads_and_is_rigid(path: Path) -> None:
    spec = load_formation(path)
    report = rigidity_report(spec.positions, spec.yaws_rad, spec.edges)
    assert spec.n >= 3 and len(set(spec.ids)) == spec.n
    assert report.rigid, f"{path.name}: rank {report.rank} < {report.required_rank}"


@pytest.mark.parametrize("path", SEQUENCES, ids=lambda p: p.stem)
def test_shipped_sequence_loads(path: Path) -> None:
    sequence = load_sequence(path)
    assert sequence.duration_s > 0 and len(sequence.entries) >= 2
    assert all(set(spec.ids) == set(sequence.agent_ids) for spec in sequence.formations)


def test_shipped_groundstation_configs_load() -> None:
    load_arena(DEPLOY / "groundstation" / "arena-default.toml")
    load_mapping(DEPLOY / "groundstation" / "joystick-default.toml")


def exec_starts(unit: Path) -> list[str]:
    line = next(x for x in unit.read_text().splitlines() if x.startswith("ExecStart="))
    return shlex.split(line.removeprefix("ExecStart="))


@pytest.mark.parametrize("unit", UNITS, ids=lambda p: p.stem)
def test_unit_runs_a_real_subcommand_with_real_flags(unit: Path) -> None:
    argv = exec_starts(unit)
    assert argv[0] == "/opt/formation/.venv/bin/formation"
    subcommand = argv[1]
    flags = {a.split("=")[0] for a in argv[2:] if a.startswith("--")}
    assert flags <= flags_of(subcommand), f"{unit.name}: {flags - flags_of(subcommand)}"


def test_units_restart_and_log_to_the_journal() -> None:
    for unit in UNITS:
        text = unit.read_text()
        assert "Restart=on-failure" in text and "RestartSec=" in text, unit.name
        assert "StandardOutput=journal" in text and "StandardError=journal" in text, unit.name


def test_mocap_unit_example_arguments_are_real_flags() -> None:
    text = (DEPLOY / "systemd" / "formation-mocap.service").read_text()
    example = re.search(r"FORMATION_MOCAP_ARGS=(.*)", text)
    assert example is not None
    flags = {a for a in shlex.split(example.group(1)) if a.startswith("--")}
    assert flags <= flags_of("mocap")


@pytest.mark.parametrize("path", sorted((DEPLOY / "vehicles").glob("*.toml")),
                         ids=lambda p: p.stem)
def test_vehicle_file_maps_to_a_valid_agent_command(path: Path) -> None:
    config = load_agent_config(path)
    args = agent_arguments(config)
    assert {a for a in args if a.startswith("--")} <= flags_of("agent")
    assert args[args.index("--id") + 1] == str(config.id)
    assert args[args.index("--mavsdk-url") + 1] == config.mavsdk_url
    out = subprocess.run([FORMATION_BIN, "agent-config", str(path)], capture_output=True,
                         text=True, timeout=60)
    assert out.returncode == 0, out.stderr
    assert shlex.split(out.stdout.strip()) == ["formation", "agent", *args]

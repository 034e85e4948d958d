"""Every shipped deploy/ config loads and validates; the systemd units match the real CLI
(subcommands and flags). What the vehicle files set: tests/test_vehicle_config.py.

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
        DEPLOY / "groundstation" / "arena-demo.toml",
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


def test_shipped_groundstation_configs_load_what_they_say() -> None:
    arena = load_arena(DEPLOY / "groundstation" / "arena-default.toml")
    assert arena.box_min_m == (-2.0, -3.0, 0.0) and arena.box_max_m == (2.0, 3.0, 4.0)
    assert arena.drives == frozenset({"vx", "vz", "scale_rate"}) and arena.rate_hz == 20.0
    demo = load_arena(DEPLOY / "groundstation" / "arena-demo.toml")
    assert demo.drives == frozenset({"vz"}) and demo.centre_m == (0.0, 0.0, 6.0)
    mapping = load_mapping(DEPLOY / "groundstation" / "joystick-default.toml")
    assert mapping.name == "xbox-linux"
    assert mapping.axes["vx"].index == 4 and mapping.axes["vx"].invert
    assert mapping.axes["yaw_rate"].limit == 45.0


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

"""`formation rigidity`: exit codes, JSON, and one-line errors for bad formation files."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from formation.errors import ConfigError
from formation.spec import load_formation
from tests.conftest import FORMATIONS

GOOD = """
name = "t"
edges = [[0, 1], [1, 2], [2, 0], [0, 2], [1, 0]]
[[agents]]
id = 0
position = [0.0, 0.0, 1.0]
yaw_deg = 0.0
[[agents]]
id = 1
position = [2.0, 0.0, 1.0]
yaw_deg = 0.0
[[agents]]
id = 2
position = [1.0, 1.7, 1.0]
yaw_deg = 0.0
"""


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "launcher", *args], capture_output=True,
                          text=True, timeout=60)


def test_rigid_formation_exits_zero_with_json_keys():
    result = run_cli("rigidity", str(FORMATIONS[0]), "--json")
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout)
    assert set(report) == {"n", "edges", "rank", "required_rank", "lambda6", "rigid"}
    assert report["rigid"] is True and report["rank"] == report["required_rank"]


def test_chain_exits_one(tmp_path: Path):
    chain = tmp_path / "chain.toml"
    chain.write_text(GOOD.replace("[[0, 1], [1, 2], [2, 0], [0, 2], [1, 0]]", "[[0, 1], [1, 2]]"))
    result = run_cli("rigidity", str(chain), "--json")
    assert result.returncode == 1
    assert json.loads(result.stdout)["rigid"] is False
    human = run_cli("rigidity", str(chain))
    assert "not rigid" in human.stdout and "flexible" in human.stdout


@pytest.mark.parametrize(
    ("old", "new", "field", "value"),
    [
        ('position = [2.0, 0.0, 1.0]\n', "", "agents[1].position", "missing"),
        ("[[0, 1], [1, 2], [2, 0]", "[[0, 7], [1, 2], [2, 0]", "edges[0]", "7"),
        ("[[0, 1], [1, 2], [2, 0]", "[[0, 0], [1, 2], [2, 0]", "edges[0]", "self-loop"),
        ("position = [0.0, 0.0, 1.0]", "position = [0.0, nan, 1.0]", "agents[0].position",
         "nan"),
        ("yaw_deg = 0.0\n[[agents]]\nid = 1", "yaw_deg = inf\n[[agents]]\nid = 1",
         "agents[0].yaw_deg", "inf"),
    ],
)
def test_bad_file_gives_one_line_error_with_file_field_and_value(tmp_path, old, new, field,
                                                                  value):
    bad = tmp_path / "bad.toml"
    assert old in GOOD
    bad.write_text(GOOD.replace(old, new, 1))
    with pytest.raises(ConfigError) as info:
        load_formation(bad)
    assert info.value.field == field
    result = run_cli("rigidity", str(bad))
    assert result.returncode == 2
    line = result.stderr.strip()
    assert "\n" not in line
    assert str(bad) in line and field in line and value in line


def test_missing_file_exits_two(tmp_path):
    assert run_cli("rigidity", str(tmp_path / "nope.toml")).returncode == 2

"""The suite's split (Makefile `test`): modules that open network sessions, start a swarm
or a simulator in real time, or talk MAVLink carry `pytest.mark.serial` and run one at a
time after the others, which run in parallel (pytest-xdist). A module that needs the
machine to itself and forgets the mark would run beside another test and fail by timing."""

from __future__ import annotations

import ast
from pathlib import Path

TESTS = Path(__file__).resolve().parent
REAL_TIME_MODULES = ("zenoh", "mavsdk", "pymavlink", "tests.swarm_harness",
                     "tests.swarm_observer", "tests.processes", "tests.faultproxy",
                     "transport.session", "transport.zenoh_config", "simulator.realtime")
"""Importing any of these means real sessions, real processes or a real-time loop."""
REAL_TIME_NAMES = ("free_port",)


def _imports(tree: ast.Module) -> tuple[set[str], set[str]]:
    modules: set[str] = set()
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            modules.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module:
            modules.add(node.module)
            names.update(alias.name for alias in node.names)
    return modules, names


def _is_serial(tree: ast.Module) -> bool:
    for node in tree.body:
        if isinstance(node, ast.Assign) and any(
                isinstance(t, ast.Name) and t.id == "pytestmark" for t in node.targets):
            return "pytest.mark.serial" in ast.unparse(node.value)
    return False


def _needs_the_machine(tree: ast.Module) -> list[str]:
    modules, names = _imports(tree)
    why = [m for m in sorted(modules)
           if any(m == r or m.startswith(r + ".") for r in REAL_TIME_MODULES)]
    return why + sorted(names & set(REAL_TIME_NAMES))


def test_every_module_that_needs_the_machine_to_itself_is_marked_serial() -> None:
    unmarked = {}
    for path in sorted(TESTS.glob("test_*.py")):
        tree = ast.parse(path.read_text())
        why = _needs_the_machine(tree)
        if why and not _is_serial(tree):
            unmarked[path.name] = why
    assert not unmarked, f"add `pytestmark = pytest.mark.serial` to: {unmarked}"


def test_the_check_sees_an_unmarked_session_and_a_marked_one() -> None:
    unmarked = ast.parse("import zenoh\n")
    marked = ast.parse("import pytest\nfrom transport.session import open_bus\n"
                       "pytestmark = [pytest.mark.serial, pytest.mark.slow]\n")
    assert _needs_the_machine(unmarked) == ["zenoh"] and not _is_serial(unmarked)
    assert _needs_the_machine(marked) == ["transport.session"] and _is_serial(marked)

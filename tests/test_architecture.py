"""The package layering of docs/architecture.md, checked on every import statement."""

from __future__ import annotations

import ast

import pytest

from tests.conftest import REPO

PACKAGES = ("formation", "protocol", "transport", "simulator", "agent", "groundstation",
            "mocap", "campaign", "launcher")
ALLOWED = {
    "formation": {"formation"},
    "protocol": {"protocol"},
    "transport": {"transport", "protocol", "formation"},
    "simulator": {"simulator", "transport", "protocol", "formation"},
    "agent": {"agent", "transport", "protocol", "formation"},
    "groundstation": {"groundstation", "transport", "protocol", "formation"},
    "mocap": {"mocap", "transport", "protocol", "formation"},
    "campaign": set(PACKAGES),
    "launcher": set(PACKAGES),
}
THIRD_PARTY_OF_PROTOCOL = {"msgpack", "numpy"}


def imported_top_levels(path) -> set[str]:
    tree = ast.parse(path.read_text())
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names |= {alias.name.split(".")[0] for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
            names.add(node.module.split(".")[0])
    return names


@pytest.mark.parametrize("package", PACKAGES)
def test_package_imports_only_what_the_layering_allows(package):
    for path in sorted((REPO / package).rglob("*.py")):
        siblings = imported_top_levels(path) & set(PACKAGES)
        assert siblings <= ALLOWED[package], f"{path.relative_to(REPO)} imports {siblings}"


def test_protocol_depends_only_on_msgpack_and_numpy():
    import sys

    stdlib = set(sys.stdlib_module_names)
    for path in sorted((REPO / "protocol").rglob("*.py")):
        external = imported_top_levels(path) - stdlib - {"protocol", "__future__"}
        assert external <= THIRD_PARTY_OF_PROTOCOL, f"{path.relative_to(REPO)}: {external}"

"""Shared test fixtures."""

from __future__ import annotations

import socket
from pathlib import Path

import pytest
from hypothesis import settings

REPO = Path(__file__).resolve().parent.parent
FORMATIONS = sorted((REPO / "deploy" / "formations").glob("*.toml"))


# Property tests check values, not speed (benchmarks measure speed): no per-example deadline,
# which a worker at `nice 19` beside the real-time tests (Makefile `test`) would miss.
settings.register_profile("suite", deadline=None)
settings.load_profile("suite")


def free_port() -> int:
    """A TCP/UDP port that is free on loopback right now."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def repo() -> Path:
    return REPO


@pytest.fixture(scope="session")
def shared_nmpc_cache() -> Path:
    """The NMPC build cache every process uses ($FORMATION_CACHE_DIR, else
    ~/.cache/bearing-formations), for the test modules that do not test the cache itself:
    each problem is compiled once, for them, the lock-step flights and the agent processes
    alike (the cache's own tests build into empty directories)."""
    from formation.cache import default_cache_dir

    return default_cache_dir()

"""Every `formation` process (agents, simulator, ground station) imports launcher.cli at
start: the figure library stays out of it until a figure is drawn."""

from __future__ import annotations

import subprocess
import sys

from tests.conftest import REPO

HEAVY_FOR_A_START = ("matplotlib", "scipy", "pandas")


def test_the_cli_starts_without_the_figure_library() -> None:
    probe = ("import sys, launcher.cli; "
             f"print(' '.join(m for m in {HEAVY_FOR_A_START!r} if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", probe], cwd=REPO, capture_output=True,
                         text=True, timeout=120, check=True)
    assert out.stdout.strip() == "", f"imported at start-up: {out.stdout.strip()}"

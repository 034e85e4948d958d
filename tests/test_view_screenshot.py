"""groundstation.view_screenshot: the cursor's place, and a clear error without a graphics
adapter (the real `rerun --headless` viewer, with no Vulkan driver it can load). The picture
itself needs a Vulkan driver, which CI has not: docs/view.md shows it and the script."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from groundstation.view_screenshot import cursor_ns
from tests.conftest import free_port
from tests.test_recording_scene import write_raw

pytestmark = pytest.mark.serial

REPO = Path(__file__).resolve().parents[1]


def test_the_cursor_counts_from_the_start_or_back_from_the_end_and_stays_in_the_flight():
    start, end = 10_000_000_000, 25_000_000_000
    assert cursor_ns(start, end, 2.0) == 12_000_000_000
    assert cursor_ns(start, end, -1.0) == 24_000_000_000
    assert cursor_ns(start, end, 60.0) == end
    assert cursor_ns(start, end, -60.0) == start


def test_without_a_graphics_adapter_it_says_which_driver_to_install(tmp_path):
    pytest.importorskip("rerun")
    recording = tmp_path / "flight.mcap"
    write_raw(recording)
    env = dict(os.environ, VK_ICD_FILENAMES=str(tmp_path / "no-such-icd.json"))
    run = subprocess.run([sys.executable, "-m", "groundstation.view_screenshot", str(recording),
                          str(tmp_path / "out.png"), "--port", str(free_port())],
                         cwd=REPO, env=env, capture_output=True, text=True, timeout=120)
    assert run.returncode == 1, run.stderr[-2000:]
    assert "mesa-vulkan-drivers" in run.stderr
    assert (tmp_path / "flight.rrd").is_file() and not (tmp_path / "out.png").exists()

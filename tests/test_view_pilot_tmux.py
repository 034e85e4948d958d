"""`formation swarm --input keyboard` in a real terminal (tmux): the monitor comes out on the
pilot's screen, keys go in (w steps vx, c zeroes it, l lands), and Ctrl-C stops the whole
swarm with exit 0 and the swarm report.

The swarm flies `--vehicle zenoh` (the lighter path: a mavsdk swarm of 3 under this machine's
load did not always reach 'flying'); a zenoh vehicle never disarms, so the flight ends on
Ctrl-C here, not on 'landed' (which ends a mavsdk flight: launcher.swarm.pilot_done).
"""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import pytest

from tests.conftest import REPO, free_port

pytestmark = [pytest.mark.serial, pytest.mark.slow,
              pytest.mark.skipif(shutil.which("tmux") is None, reason="tmux not installed")]


class Tmux:
    """One detached tmux server of our own (-L socket), one window running `command`."""

    def __init__(self, command: str, socket: str) -> None:
        self.socket = socket
        # the test's environment carries COLUMNS=80 LINES=24, which Rich would believe over
        # the pane's real size; a pilot's shell has the terminal's own
        self.tmux("new-session", "-d", "-s", "pilot", "-x", "150", "-y", "60",
                  f"unset COLUMNS LINES; {command}")
        self.tmux("set-option", "-t", "pilot", "window-size", "manual")
        self.tmux("resize-window", "-t", "pilot", "-x", "150", "-y", "60")

    def tmux(self, *args: str) -> str:
        return subprocess.run(["tmux", "-L", self.socket, *args], capture_output=True,
                              text=True, timeout=20, check=True).stdout

    def screen(self) -> str:
        return self.tmux("capture-pane", "-p", "-t", "pilot", "-S", "-200")

    def keys(self, *keys: str) -> None:
        for key in keys:
            self.tmux("send-keys", "-t", "pilot", key)
            time.sleep(0.3)

    def wait_for(self, found: Callable[[str], bool], timeout_s: float, what: str) -> str:
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            screen = self.screen()
            if found(screen):
                return screen
            time.sleep(0.5)
        size = self.tmux("display", "-p", "-t", "pilot", "#{window_width}x#{window_height}")
        raise AssertionError(f"{what} not on the {size.strip()} screen after {timeout_s} s:\n"
                             f"{self.screen()}")

    def close(self) -> None:
        subprocess.run(["tmux", "-L", self.socket, "kill-server"], capture_output=True,
                       timeout=20)


def flying_rows(screen: str) -> int:
    """Agent rows of the monitor's last frame that say 'flying'."""
    last = screen.rsplit("agents", 1)[-1]
    return len(re.findall(r"^\|\s+\d+\s+\|\s+yes\s+\|\s+flying\s+\|", last, re.M))


def test_keyboard_pilot_flies_and_lands_the_swarm_from_one_terminal(tmp_path: Path):
    command = (f"cd {REPO} && {sys.executable} -m launcher swarm --agents 3 --input keyboard "
               "--vehicle zenoh "
               f"--zenoh-listen tcp/127.0.0.1:{free_port()} --log-dir {tmp_path}; "
               "echo PILOT-EXIT=$?; sleep 120")
    term = Tmux(command, f"formation-pilot-{free_port()}")
    try:
        term.wait_for(lambda s: flying_rows(s) == 3, 240.0, "three agents flying")
        term.keys("w", "w")
        term.wait_for(lambda s: "v=(+1.00,+0.00,+0.00)" in s.rsplit("M_d", 1)[-1], 20.0,
                      "M_d vx +1.00 after two 'w'")
        term.keys("c")
        term.wait_for(lambda s: "v=(+0.00,+0.00,+0.00)" in s.rsplit("M_d", 1)[-1], 20.0,
                      "M_d zero after 'c'")
        term.keys("l")
        term.wait_for(lambda s: "landing" in s.rsplit("agents", 1)[-1], 30.0, "agents landing")
        term.keys("C-c")
        screen = term.wait_for(lambda s: "PILOT-EXIT=" in s, 120.0, "the swarm's exit")
    finally:
        term.close()
    assert "PILOT-EXIT=0" in screen, screen
    assert "swarm report" in screen, screen
    assert screen.rsplit("swarm report", 1)[-1].count("landing") == 3, screen

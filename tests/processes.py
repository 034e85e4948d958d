"""Test helpers for child Python processes that print what they see."""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path

REPO = Path(__file__).resolve().parent.parent


def spawn(code: str, arg: str) -> subprocess.Popen[str]:
    """`python -c code arg` in the repository, stdout and stderr piped as text."""
    return subprocess.Popen([sys.executable, "-c", code, arg], cwd=REPO, text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)


def wait_line(proc: subprocess.Popen[str], prefix: str, timeout_s: float = 10.0) -> str:
    """The first stdout line starting with prefix; fails with the child's stderr otherwise."""
    assert proc.stdout is not None
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if line.startswith(prefix):
            return line
        if not line and proc.poll() is not None:
            break
    stderr = proc.stderr.read() if proc.stderr and proc.poll() is not None else ""
    raise AssertionError(f"no line starting with {prefix!r} within {timeout_s} s: {stderr}")

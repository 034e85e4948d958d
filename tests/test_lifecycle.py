"""A process that hangs after its stop signal prints where it hangs (transport.lifecycle)."""

from __future__ import annotations

import signal
import subprocess
import sys
import time

import pytest

from tests.conftest import REPO

pytestmark = pytest.mark.serial

HANGS_AFTER_STOP = """
import sys, time
from transport import lifecycle
lifecycle.SLOW_SHUTDOWN_S = 0.5
stop = lifecycle.stop_on_signals()
print("ready", flush=True)
stop.wait()
def closing_a_stuck_session():
    time.sleep(30)
closing_a_stuck_session()
"""


def test_a_shutdown_that_hangs_prints_every_threads_stack():
    proc = subprocess.Popen([sys.executable, "-c", HANGS_AFTER_STOP], cwd=REPO,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stdout is not None and proc.stdout.readline().strip() == "ready"
        proc.send_signal(signal.SIGINT)
        time.sleep(2.0)
    finally:
        proc.kill()
        _, stderr = proc.communicate(timeout=10)
    assert "closing_a_stuck_session" in stderr, stderr

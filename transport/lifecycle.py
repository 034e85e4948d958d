"""Process lifecycle: a stop event set by SIGINT/SIGTERM, and logging set-up."""

from __future__ import annotations

import faulthandler
import logging
import signal
import threading
from types import FrameType

SLOW_SHUTDOWN_S = 6.0
"""A process still running this long after its stop signal prints every thread's stack to
stderr (its log), so a shutdown that hangs in a native library says where."""


def stop_on_signals(*, report_slow_shutdown: bool = True) -> threading.Event:
    """An Event set on SIGINT or SIGTERM (so every loop can exit and close its session).
    A launcher, whose shutdown waits for its children, passes report_slow_shutdown=False."""
    stop = threading.Event()

    def handler(_signum: int, _frame: FrameType | None) -> None:
        if report_slow_shutdown and not stop.is_set():
            faulthandler.dump_traceback_later(SLOW_SHUTDOWN_S)
        stop.set()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)
    return stop


def setup_logging(name: str, level: str = "INFO") -> logging.Logger:
    logging.basicConfig(level=getattr(logging, level.upper(), logging.INFO),
                        format=f"%(asctime)s {name} %(levelname)s %(name)s: %(message)s")
    return logging.getLogger(name)

"""Process lifecycle: a stop event set by SIGINT/SIGTERM, and logging set-up."""

from __future__ import annotations

import logging
import signal
import threading
from types import FrameType


def stop_on_signals() -> threading.Event:
    """An Event set on SIGINT or SIGTERM (so every loop can exit and close its session)."""
    stop = threading.Event()

    def handler(_signum: int, _frame: FrameType | None) -> None:
        stop.set()

    signal.signal(signal.SIGINT, handler)
    signal.signal(signal.SIGTERM, handler)
    return stop


def setup_logging(name: str, level: str = "INFO") -> logging.Logger:
    logging.basicConfig(level=getattr(logging, level.upper(), logging.INFO),
                        format=f"%(asctime)s {name} %(levelname)s %(name)s: %(message)s")
    return logging.getLogger(name)

"""Process lifecycle: a stop event set by SIGINT/SIGTERM, logging set-up, and the
real-time scheduling a process may ask for (--realtime-priority)."""

from __future__ import annotations

import faulthandler
import logging
import os
import signal
import sys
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


REALTIME_PRIORITY_HELP = (
    "Run the real-time loop under SCHED_FIFO at this priority (1-99; 0, the default: the "
    "normal scheduler); the start-up before it stays on the normal scheduler. Needs root or "
    "CAP_SYS_NICE (docs/deploy.md); docs/runtime.md, seventh pass.")


class RealtimePriorityError(RuntimeError):
    """SCHED_FIFO was asked for and cannot be had (a bad priority, or no permission)."""


def use_realtime_priority(priority: int, *, pid: int | None = None,
                          reset_on_fork: bool = False, children: bool = True) -> None:
    """SCHED_FIFO at `priority` for every thread of this process (or of process `pid`) and
    of the processes it started (an agent's `mavsdk_server`): Zenoh's runtime and numpy's
    BLAS pool among them, and every thread they start later, which inherits it. A process
    calls it when its real-time loop starts, after its start-up (imports, the NMPC library,
    the session); a swarm's launcher calls it on its children once they all fly.
    reset_on_fork: the processes started later begin on the normal scheduler; children=False:
    not the processes it started. 0: unchanged. Raises RealtimePriorityError."""
    if priority == 0:
        return
    flags = os.SCHED_RESET_ON_FORK if reset_on_fork else 0
    if pid is None:
        _use_sched_fifo(0, priority, flags)
    for thread_id in _threads_of(pid, children):
        try:
            _use_sched_fifo(thread_id, priority, flags)
        except ProcessLookupError:  # it ended meanwhile
            continue


def _threads_of(pid: int | None, children: bool) -> list[int]:
    """The thread ids of process `pid` (None: this one, but the calling thread) and, with
    children, of every process it started (Linux: /proc/<pid>/task)."""
    import psutil

    try:
        root = psutil.Process(pid)
        pids = [root.pid, *(child.pid for child in root.children(recursive=True)
                            if children)]
    except psutil.Error:  # it ended meanwhile
        return []
    ids: list[int] = []
    for each in pids:
        try:
            ids += [int(name) for name in os.listdir(f"/proc/{each}/task")]
        except OSError:  # a child that ended meanwhile
            continue
    return [i for i in ids if pid is not None or i != threading.get_native_id()]


def _use_sched_fifo(thread_id: int, priority: int, flags: int = 0) -> None:
    """SCHED_FIFO (with `flags`) at `priority` for one thread (0: the calling one)."""
    lowest, highest = (os.sched_get_priority_min(os.SCHED_FIFO),
                       os.sched_get_priority_max(os.SCHED_FIFO))
    if not lowest <= priority <= highest:
        raise RealtimePriorityError(
            f"--realtime-priority {priority}: expected 0 (off) or {lowest}-{highest}")
    try:
        os.sched_setscheduler(thread_id, os.SCHED_FIFO | flags, os.sched_param(priority))
    except PermissionError:
        raise RealtimePriorityError(
            f"--realtime-priority {priority}: SCHED_FIFO needs root or CAP_SYS_NICE "
            "(systemd: AmbientCapabilities=CAP_SYS_NICE; docs/deploy.md)") from None


def check_realtime_priority_or_exit(priority: int) -> None:
    """A command line's --realtime-priority, checked at its start (can_use_realtime_priority;
    the loop raises itself later): one this process could not have is printed, exit 2."""
    problem = can_use_realtime_priority(priority) if priority else None
    if problem is not None:
        print(f"error: {problem}", file=sys.stderr)
        raise SystemExit(2)


def can_use_realtime_priority(priority: int) -> RealtimePriorityError | None:
    """Whether a process started from this one could run at `priority` (a launcher asks
    before it starts its children): tried on a short-lived thread of this process, so the
    caller's own scheduling is unchanged. None: it can."""
    outcome: list[RealtimePriorityError | None] = []

    def attempt() -> None:
        try:
            _use_sched_fifo(0, priority)
            outcome.append(None)
        except RealtimePriorityError as exc:
            outcome.append(exc)

    probe = threading.Thread(target=attempt, name="realtime-priority-probe")
    probe.start()
    probe.join()
    return outcome[0]

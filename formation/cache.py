"""The one on-disk cache of this project: $FORMATION_CACHE_DIR, else ~/.cache/bearing-formations.

    nmpc_*.so           compiled NMPC libraries (agent/nmpc_cache.py), each with its
                        nmpc_*.lock, held while it is built (one build for many processes)
    runs/<name>-<time>-<pid>/
                        child logs, stats and reports of `formation swarm` and `formation bench
                        swarm` runs without --log-dir; the newest KEEP_RUNS are kept
    mavsdk-tmp/<pid>/   the temporary folders MAVSDK makes (mavsdk-component-metadata-*) for
                        one process; removed when it exits, or by the next process if it was
                        killed
"""

from __future__ import annotations

import atexit
import os
import shutil
import tempfile
import time
from pathlib import Path

KEEP_RUNS = 10


def default_cache_dir() -> Path:
    env = os.environ.get("FORMATION_CACHE_DIR")
    return Path(env).expanduser() if env else Path.home() / ".cache" / "bearing-formations"


def new_run_dir(name: str) -> Path:
    """A fresh runs/<name>-<time>-<pid> folder; older runs beyond KEEP_RUNS are removed."""
    root = default_cache_dir() / "runs"
    root.mkdir(parents=True, exist_ok=True)
    runs = sorted(root.iterdir(), key=lambda p: p.stat().st_mtime)
    for old in runs[:max(len(runs) - (KEEP_RUNS - 1), 0)]:
        shutil.rmtree(old, ignore_errors=True)
    stem = f"{name}-{time.strftime('%Y%m%d-%H%M%S')}-{os.getpid()}"
    for k in range(1000):
        path = root / (stem if k == 0 else f"{stem}-{k}")
        try:
            path.mkdir()
            return path
        except FileExistsError:
            continue
    raise FileExistsError(f"{root / stem}: a thousand runs this second")


_process_tmp: Path | None = None


def private_native_tmpdir() -> Path:
    """Point this process's $TMPDIR at mavsdk-tmp/<pid> (made once, removed at exit).

    MAVSDK (C++) makes a mavsdk-component-metadata-<random> folder in $TMPDIR for every
    instance and never removes it. Python's own tempfile location is fixed first, so only
    native code (and child processes) see the new $TMPDIR. Folders of processes that no longer
    run are removed here too."""
    global _process_tmp
    if _process_tmp is not None:
        return _process_tmp
    tempfile.gettempdir()  # fix Python's temp dir before TMPDIR changes
    root = default_cache_dir() / "mavsdk-tmp"
    root.mkdir(parents=True, exist_ok=True)
    for folder in root.iterdir():
        if folder.name.isdigit() and not _pid_alive(int(folder.name)):
            shutil.rmtree(folder, ignore_errors=True)
    path = root / str(os.getpid())
    path.mkdir(exist_ok=True)
    os.environ["TMPDIR"] = str(path)
    atexit.register(shutil.rmtree, path, True)
    _process_tmp = path
    return path


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True

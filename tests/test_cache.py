"""The one cache (formation/cache.py): swarm run folders are pruned, MAVSDK's temporary
folders go with the process that made them (or with the next one, after a kill)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from formation import cache
from tests.conftest import REPO

NATIVE_TMP = """
import os, sys
from formation.cache import private_native_tmpdir
path = private_native_tmpdir()
assert os.environ["TMPDIR"] == str(path)
(path / "mavsdk-component-metadata-1234").mkdir()  # what MAVSDK leaves behind
print(path, flush=True)
"""


def test_run_folders_keep_the_newest(tmp_path: Path, monkeypatch) -> None:
    monkeypatch.setenv("FORMATION_CACHE_DIR", str(tmp_path))
    made = []
    for k in range(cache.KEEP_RUNS + 3):
        made.append(cache.new_run_dir("swarm"))  # the same name within a second, too
        os.utime(made[-1], (k, k))  # distinct ages, oldest first
    left = sorted((tmp_path / "runs").iterdir())
    assert len(left) == cache.KEEP_RUNS
    assert set(left) == set(made[-cache.KEEP_RUNS:])

def test_native_tmp_folder_goes_with_its_process_and_stale_ones_with_the_next(tmp_path: Path):
    stale = tmp_path / "mavsdk-tmp" / "4194305"  # above Linux's pid_max: not a live process
    stale.mkdir(parents=True)
    env = {**os.environ, "FORMATION_CACHE_DIR": str(tmp_path)}
    result = subprocess.run([sys.executable, "-c", NATIVE_TMP], cwd=REPO, env=env,
                            capture_output=True, text=True, timeout=60)
    assert result.returncode == 0, result.stderr
    used = Path(result.stdout.strip())
    assert used.parent == tmp_path / "mavsdk-tmp"
    assert not used.exists() and not stale.exists()

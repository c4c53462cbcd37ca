"""Files that many tests read, built once per run whatever the number of xdist workers."""

from __future__ import annotations

import fcntl
import os
import shutil
from collections.abc import Callable
from pathlib import Path

import pytest


def built_once(tmp_path_factory: pytest.TempPathFactory, name: str, build: Callable[[Path], None]) -> Path:
    """A copy, this process's own, of a directory ``build`` fills once per run.

    The first worker to ask builds it (under a lock in the run's temporary root, which the
    workers share) while any other that asks waits; each then copies it into a directory of its
    own, so that what one worker's tests write there (a composite named in the store, a new data
    file) no other worker sees, as when each built its own. ``build`` must give the same files
    whichever process runs it.
    """
    root = tmp_path_factory.getbasetemp()
    if os.environ.get("PYTEST_XDIST_WORKER"):
        root = root.parent  # pytest-of-<user>/pytest-<n>/, above each worker's popen-gw<k>/
    built = root / f"{name}-built"
    with open(root / f"{name}.lock", "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        if not built.exists():
            building = root / f"{name}-building"
            shutil.rmtree(building, ignore_errors=True)
            building.mkdir()
            build(building)
            building.rename(built)
    mine = tmp_path_factory.mktemp(name)
    shutil.copytree(built, mine, dirs_exist_ok=True)
    return mine

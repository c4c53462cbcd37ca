"""Full disks and read-only stores: a clear error, exit code 8, and the store as it was."""

import contextlib
import errno
import os
import subprocess

import pytest
from helpers import S1

from phctl.io.store import Store


@contextlib.contextmanager
def tmpfs(path, size="512k"):
    path.mkdir()
    r = subprocess.run(["mount", "-t", "tmpfs", "-o", f"size={size}", "tmpfs", str(path)], capture_output=True)
    if r.returncode != 0:
        pytest.skip("cannot mount a tmpfs here (needs root)")
    try:
        yield path
    finally:
        subprocess.run(["umount", "-l", str(path)], capture_output=True)


def fill(path, leave=2048):
    """Fill a file system until about ``leave`` bytes are free."""
    st = os.statvfs(path)
    free = st.f_bavail * st.f_frsize
    with open(path / "ballast", "wb") as f:
        f.write(b"\0" * max(0, free - leave))


def listing(root):
    return sorted(os.path.relpath(os.path.join(d, f), root) for d, _, fs in os.walk(root) for f in fs)


def test_full_disk_during_train_and_simulate(cli, small_data, tmp_path):
    with tmpfs(tmp_path / "disk") as disk:
        store = disk / "store"
        assert (
            cli(
                "train",
                "--data",
                small_data["dir"] / "s1.h5",
                "--steps",
                "20",
                "--store",
                store,
                "-q",
                "--name",
                "first",
            )[0]
            == 0
        )
        fill(disk)
        before = listing(disk)
        code, _, err = cli(
            "train", "--data", small_data["dir"] / "s2.h5", "--steps", "20", "--store", store, "-q", "--name", "second"
        )
        assert code == 8
        assert "cannot write" in err
        assert len(err.strip().splitlines()) == 1
        assert listing(disk) == before
        assert Store(store).verify() == []
        code, _, err = cli("simulate", disk / "out.h5", "-s", S1, "--trajectories", "50", "--steps", "200")
        assert code == 8
        assert "nothing was written" in err
        assert listing(disk) == before


def test_read_only_store(cli, small_data, tmp_path):
    with tmpfs(tmp_path / "ro") as disk:
        store = disk / "store"
        assert (
            cli("train", "--data", small_data["dir"] / "s1.h5", "--steps", "20", "--store", store, "-q", "--name", "m")[
                0
            ]
            == 0
        )
        subprocess.run(["mount", "-o", "remount,ro", str(disk)], check=True)
        before = listing(disk)
        code, _, err = cli("compose", "m", "m", "--coupling", small_data["dir"] / "C.npy", "--store", store)
        assert code == 8
        assert "cannot write" in err
        assert cli("rollout", "m", "--data", small_data["dir"] / "s1.h5", "--store", store, "--json")[0] == 0
        assert listing(disk) == before


def test_write_failure_midway_leaves_nothing(cli, small_data, tmp_path, monkeypatch):
    """A failure at the last moment (the rename) is reported and leaves no temporary file."""
    import phctl.io.atomic as atomic

    def boom(src, dst):
        raise OSError(errno.ENOSPC, "No space left on device")

    store = tmp_path / "store"
    monkeypatch.setattr(atomic.os, "replace", boom)
    code, _, err = cli("train", "--data", small_data["dir"] / "s1.h5", "--steps", "20", "--store", store, "-q")
    assert code == 8
    assert "No space left" in err
    assert [p for p in listing(tmp_path) if "objects" in p] == []

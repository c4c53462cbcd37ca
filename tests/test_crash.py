"""Real processes, real signals: kill -9 at any moment loses nothing and leaves nothing misleading."""

import signal
import subprocess
import sys
import time

import numpy as np
import pytest
from helpers import S1, S2

from phctl.io.hdf5 import read_trajectories
from phctl.io.models import load_model
from phctl.io.store import Store


def start(*args):
    return subprocess.Popen(
        [sys.executable, "-m", "phctl", *map(str, args)], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True
    )


def kill_after(proc, seconds):
    try:
        proc.wait(timeout=seconds)
    except subprocess.TimeoutExpired:
        proc.send_signal(signal.SIGKILL)
        proc.wait()
    return proc.returncode


def assert_store_sound(root):
    st = Store(root)
    assert st.verify() == []
    for digest in st.list_objects():
        load_model(st, digest)  # every object decodes, not just hashes
    for name, digest in st.refs().items():
        assert st.path_of(digest).is_file(), name


@pytest.mark.slow  # a 2,500-step training killed and resumed, about a minute
def test_kill_during_train_then_resume_is_bit_identical(small_data, tmp_path):
    data = small_data["dir"] / "s1.h5"
    store = tmp_path / "store"
    common = ["train", "--data", data, "--steps", "2500", "-q"]
    args = [*common, "--store", store, "--checkpoint-every", "250"]
    proc = start(*args, "--name", "resumed")
    ckpt = store / "checkpoints"
    # Wait for the event (the first checkpoint on disk, or the process's end), not for a time: a
    # cold start on a loaded 2-core CI machine can take minutes; the deadline only stops a hang.
    deadline = time.monotonic() + 600
    while not (ckpt.is_dir() and any(ckpt.iterdir())) and proc.poll() is None:
        if time.monotonic() > deadline:
            proc.kill()
            proc.wait()
            pytest.fail("no checkpoint within 600 s")
        time.sleep(0.05)
    code = kill_after(proc, 0.3)  # a little past the first checkpoint, or at once if it is done
    if code == 0:
        pytest.skip("training finished before a checkpoint could be interrupted")
    assert code == -signal.SIGKILL
    assert "resumed" not in Store(store).refs()
    assert_store_sound(store)
    resumed = subprocess.run(
        [sys.executable, "-m", "phctl", *map(str, args), "--resume", "--name", "resumed"],
        capture_output=True,
        text=True,
    )
    assert resumed.returncode == 0, resumed.stderr
    assert "resuming from step" in resumed.stderr
    straight = subprocess.run(  # the same training uninterrupted, without checkpoints, in another store
        [sys.executable, "-m", "phctl", *map(str, common), "--store", tmp_path / "other"],
        capture_output=True,
        text=True,
    )
    assert straight.returncode == 0, straight.stderr
    assert resumed.stdout.split()[-1] == straight.stdout.split()[-1]
    # The finished run removed its checkpoint. A SIGKILL that lands inside a checkpoint write leaves
    # that writer's hidden temporary (.KEY.*.tmp), which no reader takes for a checkpoint.
    assert [p.name for p in ckpt.iterdir() if not p.name.startswith(".")] == []
    assert_store_sound(store)


@pytest.mark.parametrize("delay", [1.0, pytest.param(3.5, marks=pytest.mark.slow)])  # 3.5: 12 s, slow
def test_kill_train_compose_fit_at_random_moments(small_data, tmp_path, delay):
    import shutil

    d = small_data["dir"]
    store = tmp_path / "store"
    shutil.copytree(small_data["store"], store)
    procs = [
        start("train", "--data", d / "s2.h5", "--steps", "3000", "--store", store, "-q", "--name", "new"),
        start("compose", "m1", "m2", "--coupling", d / "C.npy", "--store", store, "--name", "comp"),
        start(
            "fit-coupling",
            "m1",
            "m2",
            "--data",
            d / "c.h5",
            "--store",
            store,
            "--name",
            "fit",
            "--out",
            tmp_path / "C.npy",
        ),
    ]
    rng = np.random.default_rng(int(delay * 10))
    codes = [kill_after(p, delay + rng.uniform(0, 0.5)) for p in procs]
    assert_store_sound(store)
    refs = Store(store).refs()
    for code, name in zip(codes, ("new", "comp", "fit")):
        if code == 0:
            assert name in refs
    if (tmp_path / "C.npy").exists():
        assert np.load(tmp_path / "C.npy").shape == (4, 4)
    # Whatever was killed, running the command again succeeds.
    for args in (["compose", "m1", "m2", "--coupling", d / "C.npy", "--store", store, "--name", "comp"],):
        assert subprocess.run([sys.executable, "-m", "phctl", *map(str, args)], capture_output=True).returncode == 0
    assert_store_sound(store)
    # gc removes what dead writers left behind.
    subprocess.run([sys.executable, "-m", "phctl", "store", "gc", "--store", store], check=True, capture_output=True)
    assert Store(store).temporaries() == []


@pytest.mark.parametrize("delay", [2.5])
def test_kill_during_simulate_leaves_no_partial_file(tmp_path, delay):
    out = tmp_path / "big.h5"
    proc = start(
        "simulate",
        out,
        "-s",
        S1,
        "-s",
        S2,
        "--coupling",
        tmp_path / "C.npy",
        "--trajectories",
        "400",
        "--steps",
        "3000",
    )
    subprocess.run([sys.executable, "-m", "phctl", "chain-coupling", "2", tmp_path / "C.npy"], check=True)
    code = kill_after(proc, delay)
    if out.exists():
        data = read_trajectories(out)  # if it is there, it is whole
        assert data.states.shape == (400, 3001, 4)
    else:
        assert code != 0
    visible = [p.name for p in tmp_path.iterdir() if not p.name.startswith(".")]
    assert set(visible) <= {"big.h5", "C.npy"}
    again = subprocess.run(
        [sys.executable, "-m", "phctl", "simulate", out, "-s", S1, "--trajectories", "2", "--steps", "5"],
        capture_output=True,
    )
    assert again.returncode == 0
    assert read_trajectories(out).states.shape == (2, 6, 2)

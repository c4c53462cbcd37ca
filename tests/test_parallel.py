"""Fast paths against the simple ones: ensembles against single runs, sharded against unsharded.

Several CPU devices exist only if XLA_FLAGS is set before jax starts, so the
sharded checks run in a fresh process.
"""

import dataclasses
import json
import os
import re
import subprocess
import sys

import jax
import numpy as np
import pytest
from helpers import cli_power_rounding, h5, run_cli
from helpers.models import array_leaves, identical
from helpers.scripts import last_json, run_script
from helpers.training import TRANSITIONS_CONFIG, TRANSITIONS_OPTIONS, transitions

from phctl._runtime.parallel import device_mesh, padded_count
from phctl.errors import UsageError
from phctl.io.store import open_store
from phctl.training import Checkpoints, Monitor, fit, fit_ensemble, init_model


@pytest.mark.slow
def test_ensemble_members_equal_single_runs_bit_for_bit_and_vectorized_to_rounding():
    data = transitions()
    seeds = [3, 0]
    # Two blocks of 60 of the 120 steps: the state carries across a block's end, and one block
    # program is compiled per path (blocks of 50 compiled a second one for the last 20 steps).
    alone = [
        fit(
            init_model(TRANSITIONS_CONFIG, s),
            data,
            0.01,
            dataclasses.replace(TRANSITIONS_OPTIONS, seed=s),
            monitor=Monitor(block_size=60),
        )
        for s in seeds
    ]
    exact = fit_ensemble(
        [init_model(TRANSITIONS_CONFIG, s) for s in seeds],
        data,
        0.01,
        TRANSITIONS_OPTIONS,
        seeds,
        monitor=Monitor(block_size=60),
    )
    for member, single in zip(exact, alone):
        assert identical(member.model, single.model)
        assert member.history == single.history
    assert not identical(exact[0].model, exact[1].model)  # the seeds really differ
    fast = fit_ensemble(
        [init_model(TRANSITIONS_CONFIG, s) for s in seeds], data, 0.01, TRANSITIONS_OPTIONS, seeds, vectorize=True
    )
    for member, single in zip(fast, alone):
        for a, b in zip(array_leaves(member.model), array_leaves(single.model)):
            np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-5)


def test_device_mesh_arguments():
    assert device_mesh(None) is None
    assert device_mesh(1) is None
    with pytest.raises(UsageError, match="only 1 device"):
        device_mesh(len(jax.devices()) + 1)
    for bad in ("0", "two", "-1"):
        with pytest.raises(UsageError, match="^devices"):
            device_mesh(bad)
    assert padded_count(5, None) == 5


@pytest.mark.slow  # 24 s; test_cli_rollout_sharded_over_two_devices shares out rollouts in the default run
def test_sharded_runs_equal_unsharded_on_two_cpu_devices(on_two_cpu_devices):
    result = on_two_cpu_devices("sharded_runs.py")
    assert result["devices"] == 2
    assert result["padded"] == 4
    assert result["max_param_diff"] < 1e-5  # data parallel: equal up to float32 rounding of the batch mean
    assert result["identical_members"] == [True, True, True]
    assert result["rollout_diff"] == 0.0
    assert result["metric_diff"] < 1e-5


@pytest.mark.slow  # ensembles through the CLI; test_ensemble_members_equal_single_runs... checks the same in-process
def test_cli_seeds_store_the_models_single_runs_give(cli, small_data, tmp_path):
    data, store = small_data["dir"] / "s1.h5", tmp_path / "store"
    common = ("train", "--data", data, "--steps", "60", "--batch-size", "8", "--store", store, "-q")
    code, out, _ = cli(*common, "--seeds", "2,0", "--name", "ens")
    assert code == 0
    *members, ensemble = out.split()  # a line per member, then the ensemble's
    singles = []
    for seed in (2, 0):
        code, out, _ = cli(*common, "--seed", seed)
        singles.append(out.split()[-1])
    assert members == singles  # same bits, same provenance: the same objects
    assert open_store(store).resolve("ens") == ensemble  # the name is the ensemble's
    code, out, err = cli(*common, "--seeds", "2,0", "--checkpoint-every", "20", "--resume")
    assert code == 0
    assert "no checkpoint of this run found" in err
    assert out.split()[:-1] == singles
    assert not any((store / "checkpoints").iterdir())  # written every 20 steps, removed once stored
    code, out, _ = cli("store", "ls", "--store", store)
    assert "ens-2" in out
    assert "ens-0" in out
    assert "seed 2" in out
    code, out, err = run_cli(*common, "--seeds", "0,2")  # a fresh process: by default a device per core
    assert code == 0, err
    assert out.split()[:-1] == singles[::-1]
    if len(os.sched_getaffinity(0)) >= 2:
        assert "on 2 devices" in err
    code, out, _ = cli(*common, "--seeds", "0-1", "--vectorize")
    assert code == 0
    assert out.split()[1] != singles[1]


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (("--seeds", "3-1"), "--seeds takes"),
        (("--seeds", "1,1"), "twice"),
        (("--seeds", ""), "--seeds takes"),
        (("--vectorize",), "needs --seeds"),
        (("--devices", "zero"), "--devices takes"),
    ],
)
def test_cli_bad_ensemble_options(cli, small_data, tmp_path, args, message):
    store = tmp_path / "store"
    code, out, err = cli("train", "--data", small_data["dir"] / "s1.h5", "--steps", "10", "--store", store, *args)
    assert code == 2
    assert message in err
    assert out == ""
    assert not (store / "objects").exists() or not any((store / "objects").rglob("*"))


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


# What the coordinator (process 0's gRPC server) says when another process took its port between
# _free_port() and its own bind.
PORT_TAKEN = re.compile(r"address already in use|failed to bind|no address added|failed to add port", re.IGNORECASE)


def _two_processes(argv: list[str], store, attempts: int = 3) -> list[tuple[int, str, str]]:
    """``python argv`` as processes 0 and 1 of a jax.distributed run on a free port, each with a
    store of its own: (exit code, stdout, stderr) of each. A port another process took before the
    coordinator bound it is retried on another; each process is waited for (its exit, not a
    sleep), and killed if it outlives the timeout."""
    for attempt in range(attempts):
        port = _free_port()
        procs = []
        for rank in (0, 1):
            env = {
                **os.environ,
                "JAX_COORDINATOR_ADDRESS": f"localhost:{port}",
                "JAX_NUM_PROCESSES": "2",
                "JAX_PROCESS_ID": str(rank),
                "JAX_PLATFORMS": "cpu",
            }
            procs.append(
                subprocess.Popen(
                    [sys.executable, *argv, "--store", str(store / str(rank))],
                    env=env,
                    stdout=subprocess.PIPE,
                    stderr=subprocess.PIPE,
                    text=True,
                )
            )
        try:
            first = procs[0].communicate(timeout=900)
            if procs[0].returncode != 0 and PORT_TAKEN.search(first[1]) and attempt + 1 < attempts:
                procs[1].kill()  # it would wait for a coordinator that never started
                procs[1].communicate()
                continue
            second = procs[1].communicate(timeout=900)
        finally:
            for p in procs:
                if p.poll() is None:
                    p.kill()
                    p.communicate()
        return [(procs[0].returncode, *first), (procs[1].returncode, *second)]
    raise AssertionError("unreachable: the last attempt returns")


@pytest.mark.slow
def test_distributed_ensemble_across_two_processes(cli, small_data, tmp_path):
    """Two processes joined by jax.distributed (as two hosts would be): process 0 stores
    exactly the models that single runs give; process 1 writes nothing."""
    data, store = small_data["dir"] / "s1.h5", tmp_path / "store"
    args = [
        "-m",
        "phctl",
        "train",
        "--data",
        str(data),
        "--steps",
        "60",
        "--batch-size",
        "8",
        "-q",
        "--seeds",
        "0-2",
        "--distributed",
    ]
    results = _two_processes(args, store)
    outs = [(out, err) for _, out, err in results]
    assert [code for code, _, _ in results] == [0, 0], outs[0][1] + outs[1][1]
    # stdout holds the hashes alone, a line per member, then the ensemble's (gloo's connection lines go to stderr)
    hashes = outs[0][0].split()[:-1]
    assert outs[1][0] == ""
    singles = []
    for seed in range(3):
        code, out, err = cli(
            "train",
            "--data",
            data,
            "--steps",
            "60",
            "--batch-size",
            "8",
            "-q",
            "--seed",
            seed,
            "--store",
            tmp_path / "single",
        )
        singles.append(out.split()[-1])
    assert hashes == singles
    assert not (store / "1" / "objects").exists() or not any((store / "1" / "objects").rglob("*"))


@pytest.mark.slow
def test_cli_rollout_sharded_over_two_devices(cli, small_data, tmp_path):
    import h5py

    common = ("rollout", "m1", "--data", small_data["dir"] / "s1.h5", "--store", small_data["store"], "--json")
    code, out, _ = cli(*common, "--out", tmp_path / "one.h5")
    assert code == 0
    plain = json.loads(out)
    code, out, err = run_cli(*common, "--out", tmp_path / "two.h5", "--devices", "2")  # 8 trajectories, 2 devices
    assert code == 0, err
    sharded = json.loads(out)
    # The states may differ by float32 rounding (XLA may compile a device's share of the batch
    # differently): up to 1e-6 (1 + |x|), as checked below. The errors are means of norms of state
    # differences, so by the triangle inequality they move no further than the states do.
    state_tol = 1e-6 * (1 + plain["mean_state_norm"])
    for key, value in plain.items():
        if key == "max_power_violation":
            # Zero up to rounding (2-D model, 1 input): each run's value is within the bound of 0.
            assert abs(sharded[key] - value) <= 2 * cli_power_rounding(plain, terms=3), key
        elif isinstance(value, float):
            assert abs(sharded[key] - value) <= state_tol, key
    with h5py.File(tmp_path / "one.h5") as a, h5py.File(tmp_path / "two.h5") as b:
        np.testing.assert_allclose(h5.array(a, "states"), h5.array(b, "states"), rtol=1e-6, atol=1e-6)


def test_bad_ensemble_options_are_refused_before_jax_is_imported():
    bad = (["train", "--data", "x.h5", "--seeds", "0-x"], ["train", "--data", "x.h5", "--vectorize"])
    p = run_script("main_without_jax.py", *map(json.dumps, bad))
    assert last_json(p) == {"codes": [2, 2], "jax_imported": False}, p.stdout + p.stderr


@pytest.mark.slow  # 30 s; test_crash and test_horizon resume through checkpoints in the default run
def test_ensemble_checkpoint_through_the_store_resumes_to_the_same_models(tmp_path):
    from phctl.io.checkpoints import load_checkpoint, save_checkpoint
    from phctl.io.store import Store
    from phctl.training import initial_ensemble_state

    data, seeds = transitions(), [1, 4]

    def models():
        return [init_model(TRANSITIONS_CONFIG, s) for s in seeds]

    whole = fit_ensemble(models(), data, 0.01, TRANSITIONS_OPTIONS, seeds)
    saved = []
    fit_ensemble(models(), data, 0.01, TRANSITIONS_OPTIONS, seeds, checkpoints=Checkpoints(every=50, save=saved.append))
    assert [s.step for s in saved] == [50, 100]
    store = Store(tmp_path / "store")
    save_checkpoint(store, "key", saved[0])
    state = load_checkpoint(store, "key", initial_ensemble_state(models(), TRANSITIONS_OPTIONS))
    assert state is not None
    assert state.step == 50
    assert len(state.history) == 2
    resumed = fit_ensemble(models(), data, 0.01, TRANSITIONS_OPTIONS, seeds, checkpoints=Checkpoints(resume=state))
    for a, b in zip(whole, resumed):
        assert identical(a.model, b.model)
        assert a.history == b.history

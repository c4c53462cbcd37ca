"""Fast paths against the simple ones: ensembles against single runs, sharded against unsharded.

Several CPU devices exist only if XLA_FLAGS is set before jax starts, so the
sharded checks run in a fresh process.
"""

import dataclasses
import json
import os
import subprocess
import sys
import textwrap

import jax
import numpy as np
import pytest

from phctl._runtime.parallel import device_mesh, padded_count
from phctl.errors import InvalidInputError
from phctl.models import PHNNConfig
from phctl.training import Checkpoints, Monitor, TrainOptions, fit, fit_ensemble, init_model


def _data(n=400, seed=0, noise=0.0):
    """Transitions of a damped oscillator, enough for a short run."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(-1, 1, (n, 2)).astype(np.float32)
    u = rng.uniform(-1, 1, (n, 1)).astype(np.float32)
    f = np.stack([x[:, 1], -x[:, 0] - 0.5 * x[:, 1] + u[:, 0]], axis=1)
    return x, u, (x + 0.01 * f + noise * rng.normal(size=x.shape)).astype(np.float32)


def _leaves(model):
    import equinox as eqx

    return [np.asarray(a) for a in jax.tree_util.tree_leaves(eqx.filter(model, eqx.is_array))]


def _identical(a, b) -> bool:
    return all(np.array_equal(x, y) for x, y in zip(_leaves(a), _leaves(b)))


CONFIG = PHNNConfig(2, 1, width=16)
OPTIONS = TrainOptions(steps=120, batch_size=16)


def test_ensemble_members_equal_single_runs_bit_for_bit_and_vectorized_to_rounding():
    data = _data()
    seeds = [3, 0]
    alone = [
        fit(init_model(CONFIG, s), data, 0.01, dataclasses.replace(OPTIONS, seed=s), monitor=Monitor(block_size=50))
        for s in seeds
    ]
    exact = fit_ensemble(
        [init_model(CONFIG, s) for s in seeds], data, 0.01, OPTIONS, seeds, monitor=Monitor(block_size=50)
    )
    for member, single in zip(exact, alone):
        assert _identical(member.model, single.model)
        assert member.history == single.history
    assert not _identical(exact[0].model, exact[1].model)  # the seeds really differ
    fast = fit_ensemble([init_model(CONFIG, s) for s in seeds], data, 0.01, OPTIONS, seeds, vectorize=True)
    for member, single in zip(fast, alone):
        for a, b in zip(_leaves(member.model), _leaves(single.model)):
            np.testing.assert_allclose(a, b, rtol=1e-4, atol=1e-5)


def test_device_mesh_arguments():
    assert device_mesh(None) is None
    assert device_mesh(1) is None
    with pytest.raises(InvalidInputError, match="only 1 device"):
        device_mesh(len(jax.devices()) + 1)
    for bad in ("0", "two", "-1"):
        with pytest.raises(InvalidInputError, match="^devices"):
            device_mesh(bad)
    assert padded_count(5, None) == 5


SHARDED = textwrap.dedent("""
    import dataclasses, json, sys
    import numpy as np
    sys.path.insert(0, {tests!r})
    from test_parallel import CONFIG, OPTIONS, _data, _identical, _leaves
    from phctl.metrics import evaluate
    from phctl._runtime.parallel import device_mesh, padded_count
    from phctl.training import Checkpoints, Monitor, init_model, fit, fit_ensemble

    mesh = device_mesh("all")
    data = _data()
    # Noisy targets keep the gradients far above Adam's eps: near 1e-8 its normalised step
    # would turn the rounding of a batch mean into a visible difference in the parameters.
    noisy = _data(noise=0.1)
    plain = fit(init_model(CONFIG, 0), noisy, 0.01, OPTIONS)
    sharded = fit(init_model(CONFIG, 0), noisy, 0.01, OPTIONS, mesh=mesh)
    diff = max(float(np.max(np.abs(a - b))) for a, b in zip(_leaves(plain.model), _leaves(sharded.model)))
    seeds = [0, 1, 2]  # three members on two devices: the last share is padded
    members = fit_ensemble([init_model(CONFIG, s) for s in seeds], data, 0.01, OPTIONS, seeds, mesh=mesh)
    alone = [fit(init_model(CONFIG, s), data, 0.01, dataclasses.replace(OPTIONS, seed=s)) for s in seeds]
    x = np.asarray(data[0][:15]).reshape(5, 3, 2)  # five short "trajectories"
    u = np.zeros((5, 2, 1), np.float32)
    m1, p1 = evaluate(plain.model, x, u, 0.01)
    m2, p2 = evaluate(plain.model, x, u, 0.01, mesh=mesh)
    print(json.dumps({{
        "devices": mesh.size, "padded": padded_count(3, mesh), "max_param_diff": diff,
        "identical_members": [_identical(m.model, a.model) for m, a in zip(members, alone)],
        "rollout_diff": float(np.max(np.abs(np.asarray(p1) - np.asarray(p2)))),
        "metric_diff": max(abs(m1[k] - m2[k]) / max(abs(m1[k]), 1e-12) for k in m1),
    }}))
""")


@pytest.mark.slow  # 24 s; test_cli_rollout_sharded_over_two_devices shares out rollouts in the default run
def test_sharded_runs_equal_unsharded_on_two_cpu_devices(on_two_cpu_devices):
    result = on_two_cpu_devices(SHARDED.format(tests=os.path.dirname(__file__)))
    assert result["devices"] == 2
    assert result["padded"] == 4
    assert result["max_param_diff"] < 1e-5  # data parallel: equal up to float32 rounding of the batch mean
    assert result["identical_members"] == [True, True, True]
    assert result["rollout_diff"] == 0.0
    assert result["metric_diff"] < 1e-5


@pytest.mark.slow  # ensembles through the CLI; test_ensemble_members_equal_single_runs... checks the same in-process
def test_cli_seeds_store_the_models_single_runs_give(cli, small_data, tmp_path):
    from conftest import run_cli

    data, store = small_data["dir"] / "s1.h5", tmp_path / "store"
    common = ("train", "--data", data, "--steps", "60", "--batch-size", "8", "--store", store, "-q")
    code, out, _ = cli(*common, "--seeds", "2,0", "--name", "ens")
    assert code == 0
    ensemble = out.split()
    singles = []
    for seed in (2, 0):
        code, out, _ = cli(*common, "--seed", seed)
        singles.append(out.split()[-1])
    assert ensemble == singles  # same bits, same provenance: the same objects
    code, out, err = cli(*common, "--seeds", "2,0", "--checkpoint-every", "20", "--resume")
    assert code == 0
    assert "no checkpoint of this run found" in err
    assert out.split() == singles
    assert not any((store / "checkpoints").iterdir())  # written every 20 steps, removed once stored
    code, out, _ = cli("store", "ls", "--store", store)
    assert "ens-2" in out
    assert "ens-0" in out
    assert "seed 2" in out
    code, out, err = run_cli(*common, "--seeds", "0,2")  # a fresh process: by default a device per core
    assert code == 0, err
    assert out.split() == singles[::-1]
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
    assert code in (2, 3)
    assert message in err
    assert out == ""
    assert not (store / "objects").exists() or not any((store / "objects").rglob("*"))


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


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
                [sys.executable, *args, "--store", str(store / str(rank))],
                env=env,
                stdout=subprocess.PIPE,
                stderr=subprocess.PIPE,
                text=True,
            )
        )
    outs = [p.communicate(timeout=300) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], outs[0][1] + outs[1][1]
    hashes = outs[0][0].split()  # stdout holds the hashes alone (gloo's connection lines go to stderr)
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


def test_cli_rollout_sharded_over_two_devices(cli, small_data, tmp_path):
    import h5py
    from conftest import cli_power_rounding, run_cli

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
        np.testing.assert_allclose(a["states"][...], b["states"][...], rtol=1e-6, atol=1e-6)


def test_bad_ensemble_options_are_refused_before_jax_is_imported():
    code = (
        "import sys; from phctl.cli import main; "
        "codes = [main(['train', '--data', 'x.h5', '--seeds', '0-x']), main(['train', '--data', 'x.h5', '--vectorize'])]; "
        "print(codes, 'jax' in sys.modules)"
    )
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert p.stdout.split("\n")[0] == "[2, 2] False", p.stdout + p.stderr


@pytest.mark.slow  # 30 s; test_crash and test_horizon resume through checkpoints in the default run
def test_ensemble_checkpoint_through_the_store_resumes_to_the_same_models(tmp_path):
    from phctl.io.checkpoints import load_checkpoint, save_checkpoint
    from phctl.io.store import Store
    from phctl.training import initial_ensemble_state

    data, seeds = _data(), [1, 4]

    def models():
        return [init_model(CONFIG, s) for s in seeds]

    whole = fit_ensemble(models(), data, 0.01, OPTIONS, seeds)
    saved = []
    fit_ensemble(models(), data, 0.01, OPTIONS, seeds, checkpoints=Checkpoints(every=50, save=saved.append))
    assert [s.step for s in saved] == [50, 100]
    store = Store(tmp_path / "store")
    save_checkpoint(store, "key", saved[0])
    state = load_checkpoint(store, "key", initial_ensemble_state(models(), OPTIONS))
    assert state.step == 50
    assert len(state.history) == 2
    resumed = fit_ensemble(models(), data, 0.01, OPTIONS, seeds, checkpoints=Checkpoints(resume=state))
    for a, b in zip(whole, resumed):
        assert _identical(a.model, b.model)
        assert a.history == b.history

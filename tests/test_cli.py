"""The command line, driven as a user drives it."""

import json
import os

import h5py
import numpy as np
import pytest
from helpers import S1, S2, cli_power_rounding, h5, run_cli
from helpers.scripts import last_json, run_script


def snapshot(*dirs):
    """Every file under the given directories (to check that nothing was written)."""
    out = set()
    for d in dirs:
        for root, _, files in os.walk(d):
            out.update(os.path.join(root, f) for f in files)
    return out


def test_help_version_and_usage_errors():
    code, out, err = run_cli("--help")
    assert code == 0
    for cmd in ("simulate", "train", "compose", "fit-coupling", "rollout", "store", "demo"):
        assert cmd in out
    code, out, _ = run_cli("--version")
    assert code == 0
    assert out.startswith("phctl ")
    code, out, err = run_cli("train", "--steps", "abc")
    assert code == 2
    assert len(err.strip().splitlines()) == 1
    assert "Traceback" not in err
    code, _, err = run_cli("rollout")
    assert code == 2
    assert len(err.strip().splitlines()) == 1


@pytest.mark.slow  # 50 s: the same pipeline runs in-process in test_workflows.py, and fresh processes in test_cold_start.py
def test_pipeline_end_to_end(cli, tmp_path):
    """simulate -> train -> compose -> fit-coupling -> rollout; the model commands as separate processes."""
    store = tmp_path / "store"
    env_store = ("--store", store)
    assert run_cli("simulate", tmp_path / "a.h5", "-s", S1, "--trajectories", "4", "--steps", "40")[0] == 0
    # The rest of the data in-process (the same code; a process each costs seconds of start-up).
    assert (
        cli("simulate", tmp_path / "b.h5", "-s", S2, "--trajectories", "4", "--steps", "40", "--control", "sine")[0]
        == 0
    )
    assert cli("chain-coupling", "2", tmp_path / "C.npy")[0] == 0
    assert (
        cli(
            "simulate",
            tmp_path / "c.h5",
            "-s",
            S1,
            "-s",
            S2,
            "--coupling",
            tmp_path / "C.npy",
            "--trajectories",
            "3",
            "--steps",
            "40",
            "--control",
            "sine",
            "--control-on",
            "2",
        )[0]
        == 0
    )
    code, out, err = run_cli(
        "train", "--data", tmp_path / "a.h5", "--test", tmp_path / "a.h5", "--steps", "200", "--name", "one", *env_store
    )
    assert code == 0, err
    h1 = out.strip().splitlines()[-1]
    assert len(h1) == 64
    assert (store / "objects" / h1[:2] / h1[2:]).is_file()
    code, out, err = run_cli("train", "--data", tmp_path / "b.h5", "--steps", "200", "--name", "two", *env_store)
    h2 = out.strip().splitlines()[-1]
    code, out, err = run_cli("compose", "one", h2[:8], "--coupling", tmp_path / "C.npy", "--name", "pair", *env_store)
    assert code == 0, err
    assert "never saw a non-zero input" in err
    hc = out.strip().splitlines()[-1]
    code, out, err = run_cli(
        "fit-coupling",
        "one",
        "two",
        "--data",
        tmp_path / "c.h5",
        "--out",
        tmp_path / "Cfit.npy",
        "--name",
        "fitted",
        *env_store,
    )
    assert code == 0, err
    assert np.load(tmp_path / "Cfit.npy").shape == (4, 4)
    code, out, err = run_cli(
        "rollout", "pair", "--data", tmp_path / "c.h5", "--json", "--out", tmp_path / "pred.h5", *env_store
    )
    assert code == 0, err
    metrics = json.loads(out.strip().splitlines()[-1])
    assert metrics["model"] == hc
    for key in ("one_step_error", "rollout_error", "max_power_violation"):
        assert np.isfinite(metrics[key])
    assert metrics["max_power_violation"] <= cli_power_rounding(metrics, terms=4 + 2)  # the pair: zero, rounded
    with h5py.File(tmp_path / "pred.h5") as f:
        assert h5.dataset(f, "states").shape == (3, 41, 4)
        assert h5.dataset(f, "controls").shape == (3, 40, 2)
    code, out, _ = cli("rollout", "pair", "--data", tmp_path / "c.h5", *env_store)
    assert code == 0
    assert "one-step error" in out
    code, out, _ = run_cli("store", "ls", *env_store)
    assert code == 0
    assert "pair" in out
    assert "fitted" in out
    code, out, _ = cli("store", "show", "one", *env_store)
    header = json.loads(out)
    assert header["kind"] == "phnn"
    assert header["provenance"]["training"]["steps"] == 200
    assert "test_one_step_error" in header["provenance"]["losses"]
    assert run_cli("store", "verify", *env_store)[0] == 0


@pytest.mark.slow
def test_training_is_bit_identical_and_hash_ignores_path(cli, small_data, tmp_path):
    d, store = small_data["dir"], tmp_path / "s"
    copy = tmp_path / "copy.h5"
    copy.write_bytes((d / "s1.h5").read_bytes())
    args = ["--steps", "300", "--store", store, "-q"]
    _, out1, _ = cli("train", "--data", d / "s1.h5", *args)
    _, out2, _ = cli("train", "--data", copy, *args)
    _, out3, _ = cli("train", "--data", d / "s1.h5", *args, "--seed", "1")
    h1, h2, h3 = (o.strip().splitlines()[-1] for o in (out1, out2, out3))
    assert h1 == h2
    assert h1 != h3
    # The same model from training blocks of a different size.
    import equinox as eqx
    import jax

    from phctl.io.hdf5 import read_trajectories
    from phctl.io.models import load_model
    from phctl.io.store import Store
    from phctl.models import PHNNConfig
    from phctl.training import Monitor, TrainOptions, fit, init_model

    data = read_trajectories(d / "s1.h5")
    x, u, xn = (a.astype(np.float32) for a in data.transitions())
    res = fit(
        init_model(PHNNConfig(2, 1, quadratic=False), 0),
        (x, u, xn),
        data.dt,
        TrainOptions(steps=300),
        monitor=Monitor(block_size=70),
    )
    _, out4, _ = cli(
        "train", "--data", d / "s1.h5", *args, "--units", "raw", "--no-quadratic"
    )  # PHNNConfig(2, 1, quadratic=False): no units, no linear start
    stored = load_model(Store(store), out4.strip().splitlines()[-1])
    same = jax.tree_util.tree_map(
        lambda a, b: bool(np.array_equal(a, b)), eqx.filter(res.model, eqx.is_array), eqx.filter(stored, eqx.is_array)
    )
    assert all(jax.tree_util.tree_leaves(same))


def bad_h5(path, **arrays_and_attrs):
    with h5py.File(path, "w") as f:
        for k, v in arrays_and_attrs.items():
            if k == "dt":
                f.attrs["dt"] = v
            else:
                f[k] = v


BAD_FILES = {
    "missing": None,
    "not_hdf5": "text",
    "no_states": {"other": np.zeros(3), "dt": 0.1},
    "rank": {"states": np.zeros((4, 5)), "dt": 0.1},
    "mismatch": {"states": np.zeros((2, 5, 2)), "controls": np.zeros((2, 3, 1)), "dt": 0.1},
    "nan": {"states": np.full((2, 5, 2), np.nan), "dt": 0.1},
    "no_dt": {"states": np.zeros((2, 5, 2))},
    "zero_dt": {"states": np.zeros((2, 5, 2)), "dt": 0.0},
}


@pytest.mark.parametrize("case", sorted(BAD_FILES))
def test_bad_data_files(cli, small_data, tmp_path, case):
    p = tmp_path / f"{case}.h5"
    spec = BAD_FILES[case]
    if spec == "text":
        p.write_text("not hdf5")
    elif spec is not None:
        bad_h5(p, **spec)
    store = small_data["store"]
    before = snapshot(store, tmp_path)
    for args in (
        ["train", "--data", p, "--steps", "10", "--store", store, "-q"],
        ["rollout", "m1", "--data", p, "--out", tmp_path / "pred.h5", "--store", store],
        ["fit-coupling", "m1", "m2", "--data", p, "--out", tmp_path / "C.npy", "--store", store],
    ):
        code, out, err = cli(*args)
        assert code == 3, err
        assert len(err.strip().splitlines()) == 1
        assert "Traceback" not in err
        assert str(p.name) in err
    assert snapshot(store, tmp_path) == before


def test_bad_couplings(cli, small_data, tmp_path):
    store = small_data["store"]
    C = small_data["C"]
    cases = {
        "shape": np.zeros((3, 3)),
        "asym": np.abs(C),
        "diag": C + np.array([[0, 1, 0, 0], [-1, 0, 0, 0], [0, 0, 0, 0], [0, 0, 0, 0]]),
        "nan": np.full((4, 4), np.nan),
        "dims": np.zeros((6, 6)),
    }
    messages = {"shape": "shape", "asym": "skew", "diag": "diagonal block", "nan": "NaN", "dims": "4 dimensions"}
    before = snapshot(store)
    for name, M in cases.items():
        np.save(tmp_path / f"{name}.npy", M)
        code, _, err = cli(
            "compose", "m1", "m2", "--coupling", tmp_path / f"{name}.npy", "--store", store, "--name", "x"
        )
        assert code == 3, (name, err)
        assert messages[name] in err, (name, err)
        assert len(err.strip().splitlines()) == 1, (name, err)
    (tmp_path / "junk.npy").write_text("junk")
    assert cli("compose", "m1", "m2", "--coupling", tmp_path / "junk.npy", "--store", store)[0] == 3
    assert cli("compose", "m1", "m2", "--coupling", tmp_path / "none.npy", "--store", store)[0] == 3
    assert snapshot(store) == before


def test_dimension_mismatch_and_unknown_refs(cli, small_data, tmp_path):
    d, store = small_data["dir"], small_data["store"]
    before = snapshot(store, tmp_path)
    code, _, err = cli("rollout", "m1", "--data", d / "c.h5", "--store", store, "--out", tmp_path / "p.h5")
    assert code == 3
    assert "dimension 4" in err
    bad_h5(tmp_path / "u2.h5", states=np.zeros((2, 5, 2)), controls=np.zeros((2, 4, 2)), dt=0.1)
    before = snapshot(store, tmp_path)
    code, _, err = cli("rollout", "m1", "--data", tmp_path / "u2.h5", "--store", store)
    assert code == 3
    assert "controls have dimension 2" in err
    code, _, err = cli("rollout", "nonexistent", "--data", d / "s1.h5", "--store", store)
    assert code == 4
    assert "no model" in err
    code, _, err = cli("compose", "m1", "../../etc/passwd", "--coupling", d / "C.npy", "--store", store)
    assert code == 4
    assert snapshot(store, tmp_path) == before


def test_ambiguous_prefix(cli, small_data, tmp_path):
    from phctl.io.store import Store

    st = Store(tmp_path / "s")
    objs = set()
    seed = 0
    # Train tiny models until two share a first hex digit pair... cheaper: fake two objects.
    for suffix in ("0" * 60, "1" * 60):
        p = st.objects / "ab" / ("cd" + suffix)
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(b"x")
    code, _, err = cli("store", "show", "abcd", "--store", st.root)
    assert code == 4
    assert "ambiguous" in err
    del objs, seed


def test_bad_subsystems(cli, tmp_path):
    out = tmp_path / "o.h5"
    for spec, msg in (
        ("pendulum3d:l=1", "unknown subsystem kind"),
        ("spring-mass-damper:m=0", "m > 0"),
        ("spring-mass-damper:m=-1", "m > 0"),
        ("spring-mass-damper:q=1", "bad parameter"),
        ("spring-mass-damper:m=abc", "must be a number"),
    ):
        code, _, err = cli("simulate", out, "-s", spec, "--trajectories", "2", "--steps", "5")
        assert code == 3
        assert msg in err
        assert len(err.strip().splitlines()) == 1
    code, _, err = cli("simulate", out, "-s", S1, "-s", S2)  # a flag missing, an option out of range: usage
    assert code == 2
    assert "--coupling" in err
    code, _, err = cli("simulate", out, "-s", S1, "--dt", "0")
    assert code == 2
    assert not out.exists()
    assert list(tmp_path.iterdir()) == []


def test_damaged_object(cli, small_data, tmp_path):
    import shutil

    store = tmp_path / "store"
    shutil.copytree(small_data["store"], store)
    digest = (store / "refs" / "m1").read_text().strip()
    path = store / "objects" / digest[:2] / digest[2:]
    os.chmod(path, 0o644)
    raw = bytearray(path.read_bytes())
    raw[len(raw) // 2] ^= 0xFF
    path.write_bytes(bytes(raw))
    before = snapshot(store, tmp_path)
    code, _, err = cli(
        "rollout", "m1", "--data", small_data["dir"] / "s1.h5", "--store", store, "--out", tmp_path / "p.h5"
    )
    assert code == 5
    assert "no longer matches its hash" in err
    assert len(err.strip().splitlines()) == 1
    code, out, err = cli("store", "verify", "--store", store)
    assert code == 5
    assert digest in out
    assert snapshot(store, tmp_path) == before


def test_diverging_training(cli, small_data, tmp_path):
    store = small_data["store"]
    before = snapshot(store)
    code, _, err = cli(
        "train", "--data", small_data["dir"] / "s1.h5", "--steps", "50", "--lr", "1e30", "--store", store, "-q"
    )
    assert code == 6
    assert err.count("\n") == 1, err
    assert "diverged" in err
    assert "--lr" in err
    # Values of 1e20 would be standardised for the networks, but H = E h and the errors' squares
    # overflow float32: refused as they are read, before anything is compiled (exit 3).
    bad_h5(
        tmp_path / "huge.h5",
        states=np.random.default_rng(0).normal(size=(2, 20, 2)) * 1e20,
        controls=np.zeros((2, 19, 1)),
        dt=0.01,
    )
    code, _, err = cli(
        "train", "--data", tmp_path / "huge.h5", "--steps", "50", "--store", store, "-q", "--name", "boom"
    )
    assert code == 3
    assert err.count("\n") == 1, err
    assert "1e-15 to 1e+15" in err
    assert "--x64" in err
    bad_h5(tmp_path / "overflow.h5", states=np.full((2, 20, 2), 1e39), dt=0.01)
    code, _, err = cli("train", "--data", tmp_path / "overflow.h5", "--steps", "50", "--store", store, "-q")
    assert code == 3
    assert "float32" in err
    assert snapshot(store) == before


def test_debug_shows_traceback(tmp_path):
    code, _, err = run_cli("--debug", "train", "--data", tmp_path / "missing.h5")
    assert code != 0
    assert "Traceback" in err
    code, _, err = run_cli("train", "--data", tmp_path / "missing.h5")
    assert code == 3
    assert "Traceback" not in err


def test_gc_and_names_through_cli(cli, small_data, tmp_path):
    import shutil

    store = tmp_path / "store"
    shutil.copytree(small_data["store"], store)
    # Other tests in this process may have left unnamed objects in the shared store: gone first.
    assert cli("store", "gc", "--store", store)[0] == 0
    np.save(tmp_path / "C3.npy", 3 * small_data["C"])  # a composite no other test names
    code, out, _ = cli("compose", "m1", "m2", "--coupling", tmp_path / "C3.npy", "--store", store)
    orphan = out.strip().splitlines()[-1]
    code, out, _ = cli("store", "gc", "--store", store)
    assert code == 0
    assert out.strip().splitlines() == [orphan]
    assert cli("store", "show", "m1", "--store", store)[0] == 0
    code, _, err = cli("train", "--data", small_data["dir"] / "s1.h5", "--name", "../x", "--store", store)
    assert code == 3
    assert "invalid name" in err


def test_warning_for_input_never_seen(cli, small_data):
    d, store = small_data["dir"], small_data["store"]
    # Subsystem 1's model never saw an input; drive subsystem 1 in the composite data.
    code, _, err = cli(
        "simulate",
        d / "drive1.h5",
        "-s",
        S1,
        "-s",
        S2,
        "--coupling",
        d / "C.npy",
        "--trajectories",
        "2",
        "--steps",
        "10",
        "--control",
        "sine",
        "--control-on",
        "1",
    )
    code, out, err = cli("compose", "m1", "m2", "--coupling", d / "C.npy", "--data", d / "drive1.h5", "--store", store)
    assert code == 0
    assert "subsystem(s) 1" in err
    code, out, err = cli("compose", "m1", "m2", "--coupling", d / "C.npy", "--data", d / "c.h5", "--store", store)
    assert code == 0
    assert "warning" not in err


@pytest.mark.slow
def test_minimal_file_without_controls(cli, tmp_path):
    """A file from another tool with only 'states' and 'dt': an unforced system with no inputs."""
    bad_h5(tmp_path / "plain.h5", states=np.random.default_rng(0).normal(size=(3, 20, 2)), dt=0.01)
    store = tmp_path / "s"
    code, out, err = cli("train", "--data", tmp_path / "plain.h5", "--steps", "20", "--store", store, "-q")
    assert code == 0, err
    digest = out.strip().splitlines()[-1]
    code, out, err = cli("rollout", digest[:6], "--data", tmp_path / "plain.h5", "--store", store, "--json")
    assert code == 0, err
    metrics = json.loads(out)
    assert metrics["max_power_violation"] <= cli_power_rounding(metrics, terms=2)  # 2 states, no input: zero, rounded


def test_help_does_not_import_jax():
    p = run_script("main_without_jax.py", json.dumps(["--help"]), json.dumps(["train", "--bogus"]))
    assert last_json(p) == {"codes": [0, 2], "jax_imported": False}, p.stderr


@pytest.mark.slow  # 15 s: compiles every command's programs for the sample data's shapes
def test_demo_runs_the_whole_experiment_on_the_sample_data(cli, tmp_path):
    """The Quick start's main job, briefly: both submodels, both composites, passive, named."""
    sample = os.path.join(os.path.dirname(__file__), "..", "sample_data")
    code, out, err = cli("demo", "--data-dir", sample, "--steps", "100", "--store", tmp_path / "store", "-q")
    assert code == 0, err
    for label in ("submodel 1", "submodel 2", "composite, known C", "composite, fitted C"):
        row = next(line for line in out.splitlines() if label in line)
        violation = float(row.split("│")[-2])  # the last column: max dH/dt - y.u
        assert violation <= 1e-5
    assert "fitted C: largest entry-wise error" in out
    code, out, _ = cli("store", "ls", "--store", tmp_path / "store")
    assert all(name in out for name in ("demo-smd1", "demo-smd2", "demo-known-C", "demo-fitted-C"))

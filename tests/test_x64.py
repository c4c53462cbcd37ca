"""--x64: training, fitting and rollout in float64, and float64 models in the store.

The commands run in-process: each turns float64 on only for its own duration
(``jax.enable_x64`` as a context), which the first test checks, so nothing here
leaks into the tests that follow in the same process.
"""

import json
import shutil

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import rounding
from helpers.models import load_composite

from phctl.cli import main
from phctl.io.models import decode, encode_composite, load_model
from phctl.io.store import Store


def _run(*args):
    return main([str(a) for a in args])


@pytest.fixture(scope="module")
def x64_store(small_data, tmp_path_factory):
    """small_data's float32 submodels m1, m2 beside w1, m1's float64 twin (in a copy of the store)."""
    d = small_data["dir"]
    out = tmp_path_factory.mktemp("x64")
    store = out / "store"
    shutil.copytree(small_data["store"], store)
    assert _run("train", "--data", d / "s1.h5", "--steps", "300", "--name", "w1", "--store", store, "-q", "--x64") == 0
    return {**small_data, "store": store, "out": out}


def _leaf_dtypes(model):
    return {str(a.dtype) for a in jax.tree_util.tree_leaves(eqx.filter(model, eqx.is_inexact_array))}


@pytest.mark.slow
def test_train_x64_is_float64_reproducible_and_leaves_jax_as_it_was(x64_store, tmp_path, capsys):
    st = Store(x64_store["store"])
    assert jax.config.read("jax_enable_x64") is False  # the commands restored the setting
    w1, m1 = st.resolve("w1"), st.resolve("m1")
    header = decode(st.get(w1))[0]
    assert header["dtype"] == "float64"
    assert decode(st.get(m1))[0]["dtype"] == "float32"
    assert w1 != m1  # same data, options and seed: another dtype is another object
    with jax.enable_x64(True):
        model = load_model(st, w1)
        assert _leaf_dtypes(model) == {"float64"}
        assert _leaf_dtypes(load_model(st, m1)) == {"float32"}  # loaded as stored, whatever the mode
    assert _leaf_dtypes(load_model(st, w1)) == {"float32"}  # without x64, JAX can hold float32 only
    # Bit-reproducible in float64: the same run into another store gives the same hash.
    capsys.readouterr()
    assert (
        _run(
            "train",
            "--data",
            x64_store["dir"] / "s1.h5",
            "--steps",
            "300",
            "--store",
            tmp_path / "other",
            "-q",
            "--x64",
        )
        == 0
    )
    assert capsys.readouterr().out.strip().splitlines()[-1] == w1


def test_float64_model_round_trips_bit_for_bit(x64_store, tmp_path):
    from phctl.io.models import encode_phnn

    st = Store(x64_store["store"])
    with jax.enable_x64(True):
        model = load_model(st, st.resolve("w1"))
        again = Store(tmp_path / "s")
        digest = again.put(encode_phnn(model, decode(st.get(st.resolve("w1")))[0]["provenance"]))
        assert digest == st.resolve("w1")
        assert eqx.tree_equal(load_model(again, digest), model)


def _fit_error(store, data, subs, C, *flags):
    out = data.parent / "C_fit.npy"
    assert _run("fit-coupling", *subs, "--data", data, "--out", out, "--store", store, *flags) == 0
    return float(np.max(np.abs(np.load(out) - C)))


@pytest.mark.slow  # 16 s; test_numerics checks the RK4 fit recovers C to 1e-10 in float64
def test_fit_coupling_resolves_c_in_float64_where_float32_cannot(x64_store):
    """On trajectories of the composite of the submodels themselves, the submodels are exact:
    the RK4 fit then recovers C to float64 rounding, which float32 cannot resolve."""
    d, o, store, C = x64_store["dir"], x64_store["out"], x64_store["store"], x64_store["C"]
    # Float32 submodels, computing in float64 because --x64 is given.
    assert _run("compose", "m1", "m2", "--coupling", d / "C.npy", "--name", "k32", "--store", store, "--x64") == 0
    assert _run("rollout", "k32", "--data", d / "c.h5", "--out", o / "p32.h5", "--store", store, "--x64", "--json") == 0
    err64 = _fit_error(store, o / "p32.h5", ["m1", "m2"], C, "--x64")
    err32 = _fit_error(store, o / "p32.h5", ["m1", "m2"], C)
    assert err64 < 1e-10 < 1e-8 < err32, (err64, err32)


@pytest.mark.slow
def test_mixed_composite_and_rollout_x64_of_a_float32_model(x64_store, capsys):
    """Float32 and float64 submodels compose; a float64 one makes the command compute in float64."""
    d, store = x64_store["dir"], x64_store["store"]
    capsys.readouterr()
    assert _run("compose", "w1", "m2", "--coupling", d / "C.npy", "--name", "mixed", "--store", store) == 0
    hc = capsys.readouterr().out.strip().splitlines()[-1]
    assert _run("rollout", "mixed", "--data", d / "c.h5", "--store", store, "--json") == 0
    out, err = capsys.readouterr()
    metrics = json.loads(out.strip().splitlines()[-1])
    assert metrics["model"] == hc
    assert all(np.isfinite(v) for k, v in metrics.items() if k not in ("model", "data"))
    assert "computing in float64" in err
    assert len(err.strip().splitlines()) == 1
    # So does a fit with a float64 submodel: no flag needed, and the composite records the precision.
    assert _run("fit-coupling", "w1", "m2", "--data", d / "c.h5", "--method", "euler", "--store", store) == 0
    out, err = capsys.readouterr()
    assert "computing in float64" in err
    assert decode(Store(store).get(out.strip().splitlines()[-1]))[0]["provenance"]["dtype"] == "float64"
    # A float32 model rolled out in float64 agrees with its float32 rollout to float32 rounding, not beyond.
    runs = []
    for flags in ((), ("--x64",)):
        assert _run("rollout", "m1", "--data", d / "s1.h5", "--store", store, "--json", *flags) == 0
        m1 = json.loads(capsys.readouterr().out.strip().splitlines()[-1])
        runs.append(m1["one_step_error"])
    scale = m1["mean_state_norm"]
    assert runs[0] != runs[1]
    # Each predicted state moves by float32 rounding of the network's sums (64 terms of |x| at most):
    # the mean error of the predictions moves no further.
    assert abs(runs[0] - runs[1]) < rounding(np.float32, 1 + scale, terms=64)
    assert (
        _run(
            "simulate",
            x64_store["out"] / "x.h5",
            "-s",
            "spring-mass-damper:m=1,k=1,b=1",
            "--trajectories",
            "1",
            "--steps",
            "5",
            "--x64",
        )
        == 0
    )
    assert _run("store", "verify", "--store", store) == 0
    assert jax.config.read("jax_enable_x64") is False


def test_state_term_is_loaded_in_its_recorded_dtype(tmp_path):
    """A float32 C_phi loads as float32 under x64 (and so does one from before its dtype was recorded)."""
    from phctl.coupling import free_entries
    from phctl.io.models import encode_phnn
    from phctl.models import PHNN, PHNNConfig, StateCoupling

    st = Store(tmp_path)
    subs = [st.put(encode_phnn(PHNN(PHNNConfig(2, 1), key=jax.random.PRNGKey(i)), {})) for i in range(2)]
    term = StateCoupling(4, free_entries((2, 2)), width=4, depth=1, key=jax.random.PRNGKey(3))
    blob = encode_composite(subs, np.zeros((4, 4)), {}, term)
    header, payload = decode(blob)
    assert header["state_coupling"]["dtype"] == "float32"
    del header["state_coupling"]["dtype"]
    old = json.dumps(header, sort_keys=True, separators=(",", ":")).encode() + b"\n" + payload
    for digest in (st.put(blob), st.put(old)):
        with jax.enable_x64(True):
            back = load_composite(st, digest)
            assert _leaf_dtypes(back.state_coupling) == {"float32"}
            assert back.coupling_vals.dtype == jnp.float64


def test_data_cast_refuses_what_float32_cannot_hold():
    from phctl._runtime.precision import as_compute_dtype
    from phctl.errors import InvalidInputError

    big = np.array([1e39])
    with pytest.raises(InvalidInputError, match=r"float32's range.*\(x64\)"):
        as_compute_dtype(big)
    (b,) = as_compute_dtype(big, x64=True)
    assert b.dtype == np.float64
    assert b[0] == 1e39

"""Hidden coordinates (train --hidden N, rollout of such a model; docs/hidden.md): the config
and its hash, the hidden start's estimate, the refusals, and, on data SciPy wrote, a learned
model that follows a validation record driven by another input, with a hidden coordinate
that is the true hidden state up to an affine map."""

from __future__ import annotations

import dataclasses
import json

import equinox as eqx
import h5py
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import h5
from helpers.hidden_plants import msd, r_squared, tanks
from helpers.models import identical

from phctl.integrate import rk4_rollout
from phctl.io.models import encode_phnn, load_model, put_named, read_header
from phctl.io.store import open_store
from phctl.models import LEGACY_CONFIG, PHNN, ModelForm, PHNNConfig, Units
from phctl.training import estimate_start, make_windows, multi_step_loss, simulate_hidden, standardise_hidden


def test_hidden_at_zero_leaves_the_stored_config_as_before():
    plain = PHNNConfig(2, 1)
    assert "hidden" not in plain.to_json()
    assert "hidden_samples" not in plain.to_json()
    assert LEGACY_CONFIG["hidden"] == 0
    config = ModelForm(hidden=1, hidden_samples=8).config(1, 1)
    assert (config.state_dim, config.measured_dim, config.hidden) == (2, 1, 1)
    assert config.to_json()["hidden"] == 1
    assert config.to_json()["hidden_samples"] == 8
    assert PHNNConfig(**{**LEGACY_CONFIG, **config.to_json()}) == config
    # a learned general J takes any total, odd ones included: 1 measured + 2 hidden
    assert ModelForm(hidden=2, structure="general").config(1, 1).state_dim == 3
    # the leaves of a model without hidden coordinates are those of before: no encoder
    model = PHNN(plain, key=jax.random.PRNGKey(0))
    assert model.encoder_weight is None
    assert model.encoder_net is None


def test_g_is_learned_by_default_with_hidden_coordinates_and_a_learned_j_only():
    """--input's default: an MLP with --hidden and --structure general (the tanks' overflow
    redirects the pump's inflow), a constant elsewhere, and whatever the user chooses."""
    assert ModelForm(hidden=1, structure="general").config(1, 1).input == "mlp"
    assert ModelForm(hidden=1, structure="general", input="constant").config(1, 1).input == "constant"
    assert ModelForm(hidden=1).config(1, 1).input == "constant"  # canonical: the Duffing's G is constant
    assert ModelForm(structure="general").config(2, 1).input == "constant"
    assert ModelForm().config(2, 1) == PHNNConfig(2, 1)  # models without hidden coordinates as before


def _hidden_model(seed=0):
    """An untrained model of one measured and one hidden coordinate, one input, float64."""
    config = ModelForm(hidden=1, hidden_samples=6, dissipation="constant").config(1, 1)
    return PHNN(config, key=jax.random.PRNGKey(seed))


def test_a_stored_hidden_model_loads_bit_for_bit(tmp_path):
    with jax.enable_x64(True):
        model = _hidden_model()
        st = open_store(tmp_path / "store")
        (digest,) = put_named(st, [encode_phnn(model, {})], [None])
        loaded = load_model(st, digest)
        assert isinstance(loaded, PHNN)
        assert loaded.hidden == 1
        assert identical(model, loaded)
        assert encode_phnn(loaded, {}) == encode_phnn(model, {})


def test_the_start_estimate_recovers_a_hidden_start_exactly(x64):
    """Gauss-Newton on the first samples finds the hidden start of the model's own motion (float64)."""
    model = _hidden_model()
    k = model.config.hidden_samples
    u = jnp.asarray(np.sin(0.3 * np.arange(40))[:, None])
    dts = jnp.full((40,), 0.1)
    truth = jnp.array([0.3, -0.7])
    states = rk4_rollout(model.vector_field, truth, u, dts)
    y = states[:, :1]
    h = estimate_start(model, y[:k], u[: k - 1], dts[: k - 1])
    assert abs(float(h[0]) - -0.7) < 1e-7
    whole = simulate_hidden(model, y[None], u[None], dts[None])
    np.testing.assert_allclose(np.asarray(whole[0]), np.asarray(states), atol=1e-6)


def test_a_hidden_simulation_takes_a_gap_in_substeps_in_its_estimate_and_its_rollout(x64):
    """The model's own motion on a grid of 0.1 s, sampled with two gaps of 0.5 s (four samples
    dropped, the input held over them), one among the first samples the start is estimated from:
    with max_step 0.1 the hidden start is recovered and the simulation is the grid's rollout at
    the kept samples (to 1e-9); with every step whole it is not."""
    model = _hidden_model()
    k = model.config.hidden_samples
    u = np.sin(0.3 * np.arange(60))[:, None]
    u[2:6], u[30:34] = u[1], u[29]  # held over each gap, as a recording's input is
    truth = jnp.array([0.3, -0.7])
    states = np.asarray(rk4_rollout(model.vector_field, truth, jnp.asarray(u), jnp.full((60,), 0.1)))
    kept = np.r_[0:2, 6:30, 34:61]  # samples 2-5 and 30-33 dropped
    dts = np.diff(kept) * 0.1
    y, uk = jnp.asarray(states[kept, :1]), jnp.asarray(u[kept[:-1]])
    split = simulate_hidden(model, y[None], uk[None], jnp.asarray(dts)[None], max_step=jnp.asarray(0.1))
    np.testing.assert_allclose(np.asarray(split[0]), states[kept], rtol=0, atol=1e-9)
    assert (
        abs(float(estimate_start(model, y[:k], uk[: k - 1], jnp.asarray(dts[: k - 1]), max_step=0.1)[0]) + 0.7) < 1e-9
    )
    whole = simulate_hidden(model, y[None], uk[None], jnp.asarray(dts)[None])
    assert np.abs(np.asarray(whole[0]) - states[kept]).max() > 1e-4  # 2.6e-4: RK4's own error over 0.5 s


def _linear_general_model() -> PHNN:
    """A general model of one measured and one hidden coordinate as a linear start leaves it:
    every network's last weights zero (H's last bias too), random constants, with units."""
    units = Units((1.0, 0.0), (2.0, 1.0), (1.5,), 3.0, 0.7)
    config = ModelForm(hidden=1, hidden_samples=4, structure="general", input="mlp").config(1, 1, units)
    model = PHNN(config, key=jax.random.PRNGKey(0))
    rng = np.random.default_rng(0)
    nets = [model.hamiltonian_net, model.dissipation_net, model.structure_net, model.encoder_net]
    nets += [model.input_net] if model.input_net is not None else []
    for i, net in enumerate(nets):
        assert net is not None
        last = net.layers[-1]
        bias = jnp.zeros_like(last.bias) if i == 0 else jnp.asarray(0.3 * rng.standard_normal(last.bias.shape))
        model = eqx.tree_at(lambda m, i=i: _nets(m)[i].layers[-1], model, eqx.tree_at(lambda layer: (layer.weight, layer.bias), last, (jnp.zeros_like(last.weight), bias)))  # fmt: skip
    return eqx.tree_at(
        lambda m: (m.quadratic_factor, m.quadratic_center, m.encoder_weight),
        model,
        (
            jnp.asarray(np.tril(0.5 + 0.3 * rng.standard_normal((2, 2)))),
            jnp.asarray(0.3 * rng.standard_normal(2)),
            jnp.asarray(0.2 * rng.standard_normal((1, 7))),
        ),
    )


def _nets(m):
    return [m.hamiltonian_net, m.dissipation_net, m.structure_net, m.encoder_net, *([m.input_net] if m.input_net is not None else [])]  # fmt: skip


@pytest.mark.slow  # 12 s of CPU in float64; the default suite's budget
def test_standardising_the_hidden_coordinate_keeps_the_outputs(x64):
    """The linear start's change of hidden coordinate h' = (h - mean) / std (Q, c, J, R, G and
    the encoder carried over) gives the same measured outputs to rounding, a hidden coordinate of
    mean 0 and standard deviation 1 over the windows, and a vector field carried by the change."""
    model = _linear_general_model()  # G(x) a network: its constant is carried (input_param alike)
    T = 60
    states = jnp.asarray((1.0 + 0.5 * np.sin(0.1 * np.arange(T + 1)))[None, :, None])
    controls = jnp.asarray(np.cos(0.07 * np.arange(T))[None, :, None])
    windows = make_windows(states, controls, np.full((1, T), 0.2), None, 20, stride=5)
    batch = windows.draw(jnp.arange(windows.count))[:4]

    def rollouts(m):
        return jax.vmap(lambda x, u, ys, d: rk4_rollout(m.vector_field, jnp.concatenate([x, m.encode_hidden(jnp.concatenate([x[None], ys[:3]]), u[:3])]), u, d))(*batch)  # fmt: skip

    before, new = rollouts(model), standardise_hidden(model, windows)
    after = rollouts(new)
    np.testing.assert_allclose(np.asarray(after[..., 0]), np.asarray(before[..., 0]), rtol=0, atol=1e-12)
    hidden = np.asarray(before[..., 1]).reshape(-1)
    mean, std = hidden.mean(), hidden.std()
    assert abs(std - 1) > 0.1  # the start was not standardised already
    np.testing.assert_allclose(np.asarray(after[..., 1]), np.asarray((before[..., 1] - mean) / std), atol=1e-12)
    x, u = jnp.array([1.3, 0.4]), jnp.array([0.7])
    f, g = model.vector_field(x, u), new.vector_field(jnp.array([1.3, (0.4 - mean) / std]), u)
    np.testing.assert_allclose(np.asarray(g), np.asarray(f) / np.array([1.0, std]), rtol=1e-12)
    J = new.structure(x)
    assert float(jnp.max(jnp.abs(J + J.T))) == 0.0  # still skew exactly


def test_the_loss_compares_the_measured_coordinates_only(x64):
    """A window's loss needs only measured states; it is zero on the model's own motion from the
    encoded start (the hidden states themselves never enter it)."""
    model = _hidden_model()
    k = model.config.hidden_samples
    u = jnp.zeros((1, 12, 1))
    dts = jnp.full((1, 12), 0.1)
    x0 = jnp.array([[0.4]])
    xs = jnp.zeros((1, 12, 1))
    # the encoder's start for these (zero) later samples, then the model's own measured motion
    y = jnp.concatenate([x0[:, None], xs[:, : k - 1]], axis=1)[0]
    h = model.encode_hidden(y, u[0, : k - 1])
    motion = rk4_rollout(model.vector_field, jnp.concatenate([x0[0], h]), u[0], dts[0])[1:, :1]
    loss = float(multi_step_loss(model, x0, u, xs, dts))
    direct = float(jnp.mean(jnp.sum(motion**2, axis=-1)))
    assert loss == pytest.approx(direct, rel=1e-12)


# --- the command line's refusals ----------------------------------------------------------------


@pytest.fixture(scope="module")
def recordings(tmp_path_factory):
    d = tmp_path_factory.mktemp("hidden")
    train, val = msd(T=400, seed=0), msd(T=400, seed=1)  # different multisines: another input signal
    return d, train, train.write(d / "train.h5"), val, val.write(d / "val.h5")


@pytest.mark.parametrize(
    ("flags", "says"),
    [
        (["--hidden", "-1", "--horizon", "32"], "whole number >= 0"),
        (["--hidden", "1.5", "--horizon", "32"], "--hidden"),
        (["--hidden", "2", "--horizon", "32"], "even number"),  # 1 measured + 2 hidden with a canonical J
        (["--hidden", "1"], "--horizon"),  # one-step prediction of a hidden state is undefined
        (["--hidden", "1", "--horizon", "8"], "--horizon K >= 16"),
        (["--hidden-samples", "4", "--horizon", "8"], "needs --hidden"),
        # velocities: the hidden coordinates are the measured positions' velocities, with a mass of their own
        (["--velocities", "--mass", "constant", "--hidden", "2", "--horizon", "32"], "give hidden 1"),
        (["--velocities", "--hidden", "1", "--horizon", "32"], "--mass constant or configuration"),
    ],
)
def test_train_refuses_bad_hidden_flags(cli, recordings, tmp_path, flags, says):
    _, _, train, _, _ = recordings
    code, out, err = cli("train", "--data", train, "--steps", "5", "--store", tmp_path / "st", *flags)
    assert code == 2, err
    assert says in err
    assert len(err.strip().splitlines()) == 1
    assert not (tmp_path / "st").exists()


def _part_with_hidden_momentum(cli, train, st, name: str, *flags):
    """``train --structure-of spring-mass-damper:b=0.3 --hidden 1`` on the position alone: the
    loaded model and its provenance."""
    code, _, err = cli(
        "train", "--data", train, "--structure-of", "spring-mass-damper:b=0.3", "--hidden", "1",
        "--horizon", "32", "--width", "8", "--store", st, "--name", name, "-q", *flags,
    )  # fmt: skip
    assert code == 0, err
    store = open_store(st)
    return load_model(store, store.resolve(name)), read_header(store, store.resolve(name))["provenance"]


def test_a_kind_of_part_trains_with_its_momentum_hidden(cli, recordings, tmp_path):
    """``--structure-of KIND --hidden N``: the data are the kind's first coordinates, the rest
    hidden. The model has the kind's J exactly, R and G on the momentum alone and a separable
    H (its mixed second derivative exactly zero) at any state, and the kind is recorded; data
    with all of the kind's coordinates and a hidden one more, and a negative count, are refused
    in one line, nothing written."""
    _, train_rec, _, val, _ = recordings
    st, short = tmp_path / "st", tmp_path / "short.h5"
    with h5py.File(short, "w") as f:  # the first 120 samples: the form is checked, not the fit (the slow test's)
        f["states"], f["controls"], f.attrs["dt"] = train_rec.measured[None, :121], train_rec.controls[None, :120], 0.1
    model, provenance = _part_with_hidden_momentum(cli, short, st, "part", "--steps", "5")
    assert provenance["part"]["kind"] == "spring-mass-damper"
    assert (model.hidden, model.measured_dim) == (1, 1)
    xs = jax.random.normal(jax.random.PRNGKey(0), (4, 2)) * jnp.array([1.0, 3.0])
    pieces = eqx.filter_jit(  # one program for the four states (eager calls would compile op by op)
        jax.vmap(
            lambda x: (
                model.structure(x),
                model.dissipation(x),
                model.input_matrix(x),
                jax.hessian(model.hamiltonian)(x),
            )
        )
    )
    J, R, G, hessian = (np.asarray(a) for a in pieces(xs))
    np.testing.assert_array_equal(J, np.broadcast_to([[0.0, 1.0], [-1.0, 0.0]], J.shape))
    np.testing.assert_array_equal(R[:, 0, :], 0.0)  # R on the momentum alone
    np.testing.assert_array_equal(R[:, :, 0], 0.0)
    assert np.all(R[:, 1, 1] >= 0.0)
    np.testing.assert_array_equal(G[:, 0, 0], 0.0)  # the force on the momentum alone
    assert np.all(G[:, 1, 0] != 0.0)
    np.testing.assert_array_equal(hessian[:, 0, 1], 0.0)  # separable: H = V(q) + T(p)

    both = tmp_path / "both.h5"
    with h5py.File(both, "w") as f:  # both coordinates measured: nothing is left to hide
        f["states"], f["controls"], f.attrs["dt"] = val.states[None], val.controls[None], val.dt
    code, _, err = cli("train", "--data", both, "--structure-of", "spring-mass-damper:b=0.3", "--hidden", "1",
                       "--horizon", "32", "--steps", "5", "--store", tmp_path / "st2")  # fmt: skip
    assert code == 3, err
    assert "measures its first 1 (dq; hidden: p)" in err
    assert len(err.strip().splitlines()) == 1
    assert not (tmp_path / "st2").exists()
    code, _, err = cli("train", "--data", short, "--structure-of", "spring-mass-damper:b=0.3", "--hidden", "-1",
                       "--horizon", "32", "--steps", "5", "--store", tmp_path / "st2")  # fmt: skip
    assert code == 2, err
    assert "whole number >= 0" in err
    assert not (tmp_path / "st2").exists()


@pytest.mark.slow  # 20-40 s on 2 cores: an ensemble's training, calibration and rollouts
def test_hidden_ensembles_train_calibrate_and_roll_out_as_their_members_do(cli, recordings, tmp_path):
    """``--hidden --seeds``: each member is the model its seed trains alone (the same bytes); the
    band is calibrated on the held-out records, each simulated whole by every member; a rollout
    of the ensemble reports each member's figures exactly as the member's own rollout does, the
    mean of the members' predictions, and each member's hidden coordinates apart."""
    _, _, train, val, val_path = recordings
    st = tmp_path / "st"
    common = ["--data", train, "--hidden", "1", "--horizon", "32", "--steps", "5", "--width", "4", "--store", st]
    code, out, err = cli("train", *common, "--test", val_path, "--seeds", "0-1", "--name", "e")
    assert code == 0, err
    *members, ensemble = out.split()
    code, out, _ = cli("train", *common, "--test", val_path, "--seed", "1", "-q")
    assert code == 0
    assert out.split()[-1] == members[1]  # the member is its seed's model alone
    header = json.loads(cli("store", "show", "e", "--store", st)[1])
    calibration = header["calibration"]
    assert calibration["coverage_after"] >= 0.9 - 1e-9
    assert "one_step_ratio" not in calibration  # a one-step prediction needs the hidden state
    code, out, err = cli("calibrate", "e", "--data", val_path, "--store", st, "--name", "again")
    assert code == 0, err
    assert out.split()[-1] == ensemble  # calibrate computes the calibration train stored
    np.save(tmp_path / "C.npy", np.array([[0, 0, 0, 0], [0, 0, 0, 1.0], [0, 0, 0, 0], [0, -1.0, 0, 0]]))
    code, out, err = cli("compose", "e", "e", "--coupling", tmp_path / "C.npy", "--store", st)
    assert code == 0, err
    code, _, err = cli("estimate", out.split()[-1], "--store", st, "--steps", "5", "--states", "4")
    assert code == 3, err
    assert "hidden coordinate" in err
    assert len(err.strip().splitlines()) == 1
    code, out, err = cli(
        "rollout", "e", "--data", val_path, "--store", st, "--json", "--members", "--out", tmp_path / "e.h5"
    )
    assert code == 0, err
    metrics = json.loads(out.strip().splitlines()[-1])
    assert metrics["model"] == ensemble
    assert metrics["calibrated"] is True
    assert metrics["coverage_90"] == pytest.approx(calibration["coverage_after"], abs=1e-12)  # the same records
    with h5py.File(tmp_path / "e.h5") as f:
        mean, each, hidden = (np.asarray(f[k]) for k in ("states", "member_states", "member_hidden_states"))
    np.testing.assert_allclose(mean, each.mean(0), rtol=1e-6, atol=1e-9)
    for i, member in enumerate(members):
        code, out, err = cli(
            "rollout", member, "--data", val_path, "--store", st, "--json", "--out", tmp_path / f"{i}.h5"
        )
        assert code == 0, err
        alone = json.loads(out.strip().splitlines()[-1])
        assert metrics["members"][i] == {k: alone[k] for k in ("rollout_error", "simulation_rms")}
        with h5py.File(tmp_path / f"{i}.h5") as f:
            np.testing.assert_array_equal(np.asarray(f["hidden_states"]), hidden[i])


@pytest.mark.slow  # 15-30 s on 2 cores: the simulation of whole records compiles its own program
def test_train_hidden_scores_held_out_records_as_rollout_does(cli, recordings, tmp_path):
    """``--test`` with hidden coordinates: no one-step error exists, so the held-out records are
    simulated whole from their estimated starts after training, and the stored figures are
    exactly the ones phctl rollout prints of that file. A test file without the inputs the
    start is estimated from is refused (exit 3, one line) before anything is trained."""
    _, _, train, val, val_path = recordings
    st = tmp_path / "st"
    common = ["--data", train, "--hidden", "1", "--horizon", "32", "--steps", "5", "--width", "4", "--store", st]
    code, out, err = cli("train", *common, "--test", val_path, "--name", "h")
    assert code == 0, err
    assert "test simulation RMS" in err
    losses = json.loads(cli("store", "show", "h", "--store", st)[1])["provenance"]["losses"]
    assert "test_one_step_error" not in losses
    code, out, err = cli("rollout", "h", "--data", val_path, "--store", st, "--json")
    assert code == 0, err
    metrics = json.loads(out.strip().splitlines()[-1])
    assert losses["test_simulation_rms"] == metrics["simulation_rms"]
    assert losses["test_rollout_error"] == metrics["rollout_error"]
    rows = [json.loads(line) for line in cli("store", "ls", "--store", st, "--json")[1].splitlines()]
    assert [r["test_simulation_rms"] for r in rows if "h" in r["names"]] == [losses["test_simulation_rms"]]
    # --eval-every: the held-out records simulated whole during training too; with no linear
    # start to fall back on, the stored model is the loop's last, so its last figure is the stored one.
    code, _, err = cli("train", *common, "--test", val_path, "--eval-every", "2", "--no-quadratic", "--name", "every")
    assert code == 0, err
    provenance = json.loads(cli("store", "show", "every", "--store", st)[1])["provenance"]
    history = [e for e in provenance["history"] if "test_error" in e]
    assert [e["step"] for e in history] == [2, 4, 5]
    assert history[-1]["test_error"] == provenance["losses"]["test_rollout_error"]
    bare = tmp_path / "bare.h5"
    with h5py.File(bare, "w") as f:
        f["states"] = val.measured[None]
        f.attrs["dt"] = val.dt
    objects = sorted(p.name for p in (st / "objects").rglob("*"))
    code, _, err = cli("train", *common, "--test", bare, "--name", "bare")
    assert code == 3, err
    assert "no controls" in err
    assert len(err.strip().splitlines()) == 1
    assert sorted(p.name for p in (st / "objects").rglob("*")) == objects


@pytest.mark.slow  # about 60 s of CPU: L-BFGS compiles its own program
def test_train_hidden_refines_with_lbfgs_after_adam(cli, recordings, tmp_path):
    """``--refine`` takes hidden coordinates: full-batch L-BFGS on the same windows (each from
    its encoded hidden start), validated on the held-out share's windows; it is recorded, never
    keeps a model worse by validation than Adam's, and the model rolls out."""
    _, _, train, _, val_path = recordings
    st = tmp_path / "st"
    code, out, err = cli(
        "train", "--data", train, "--hidden", "1", "--horizon", "32", "--steps", "30", "--width", "4",
        "--val-fraction", "0.2", "--keep", "best", "--refine", "25", "--store", st, "--name", "h", "-q",
    )  # fmt: skip
    assert code == 0, err
    provenance = json.loads(cli("store", "show", "h", "--store", st)[1])["provenance"]
    # keep best validated on the held-out fifth whole: 80 transitions from its encoded start
    assert provenance["validation"]["horizon"] == 80
    refinement = provenance["refinement"]
    assert refinement["method"] == "lbfgs"
    assert 0 < refinement["iterations"] <= 25
    assert refinement["val_error_after"] <= refinement["val_error_before"], refinement
    code, out, err = cli("rollout", "h", "--data", val_path, "--store", st, "--json")
    assert code == 0, err
    assert np.isfinite(json.loads(out.strip().splitlines()[-1])["simulation_rms"][0])


def test_rollout_refuses_short_files_and_missing_controls(cli, recordings, tmp_path):
    _, _, _, val, _ = recordings
    st = open_store(tmp_path / "st")
    put_named(st, [encode_phnn(_hidden_model(), {})], ["h"])
    short = tmp_path / "short.h5"
    with h5py.File(short, "w") as f:  # 5 samples; the start needs 6 and a prediction after them
        f["states"] = val.measured[None, :5]
        f["controls"] = val.controls[None, :4]
        f.attrs["dt"] = val.dt
    bare = tmp_path / "bare.h5"
    with h5py.File(bare, "w") as f:
        f["states"] = val.measured[None]
        f.attrs["dt"] = val.dt
    for path, says in ((short, "first 6 samples"), (bare, "no controls")):
        out = tmp_path / "out.h5"
        code, _, err = cli("rollout", "h", "--data", path, "--store", tmp_path / "st", "--out", out)
        assert code == 3, err
        assert says in err
        assert len(err.strip().splitlines()) == 1
        assert not out.exists()
    code, out, err = cli("store", "show", "h", "--store", tmp_path / "st")
    assert code == 0, err


def test_a_masked_file_is_refused_by_train_hidden_and_a_hidden_rollout(cli, recordings, tmp_path):
    """The encoder reads every sample of a window's first ones, masked or not: train --hidden and
    the rollout of a hidden model refuse a file with a mask (exit 3, one line, nothing written)."""
    _, _, _, val, _ = recordings
    masked = tmp_path / "masked.h5"
    with h5py.File(masked, "w") as f:
        f["states"] = val.measured[None]
        f["controls"] = val.controls[None]
        f["mask"] = val.measured[None] >= np.quantile(val.measured, 0.95)  # a sensor clipping at its top
        f.attrs["dt"] = val.dt
    st = open_store(tmp_path / "st")
    put_named(st, [encode_phnn(_hidden_model(), {})], ["h"])
    before = sorted(p.name for p in (tmp_path / "st").rglob("*"))
    out = tmp_path / "out.h5"
    for args in (
        ["train", "--data", masked, "--hidden", "1", "--horizon", "32", "--steps", "5"],
        ["rollout", "h", "--data", masked, "--out", out],
    ):
        code, _, err = cli(*args, "--store", tmp_path / "st")
        assert code == 3, err
        assert "'mask'" in err
        assert len(err.strip().splitlines()) == 1
    assert not out.exists()
    assert sorted(p.name for p in (tmp_path / "st").rglob("*")) == before


# --- learning from data SciPy wrote ----------------------------------------------------------------


@pytest.mark.slow
def test_msd_position_only_end_to_end(cli, recordings, tmp_path):
    """A mass-spring-damper with its position measured (noise 0.01, one forced recording): the
    learned model follows a validation record driven by another multisine within twice the
    noise, and its hidden coordinate is the momentum up to an affine map of (q, p) (R^2)."""
    _, _, train, val, val_path = recordings
    st = tmp_path / "st"
    code, out, err = cli(
        "train", "--data", train, "--hidden", "1", "--horizon", "32", "--steps", "200", "--width", "8",
        "--val-fraction", "0.2", "--keep", "best", "--store", st, "--name", "msd", "--quiet",
    )  # fmt: skip
    assert code == 0, err
    predicted = tmp_path / "pred.h5"
    code, out, err = cli("rollout", "msd", "--data", val_path, "--store", st, "--json", "--out", predicted)
    assert code == 0, err
    metrics = json.loads(out.strip().splitlines()[-1])
    assert metrics["hidden_start_samples"] == 16
    assert metrics["simulation_rms"][0] < 0.02  # the noise is 0.01
    with h5py.File(predicted) as f:
        q, h = h5.array(f, "states")[0, :, 0], h5.array(f, "hidden_states")[0, :, 0]
    assert r_squared(val.states[:, 1], np.column_stack([q, h])) > 0.99
    assert r_squared(h, val.states) > 0.99


@pytest.mark.slow
def test_a_spring_mass_damper_learned_from_its_position_has_the_springs_potential(cli, recordings, tmp_path):
    """``--structure-of spring-mass-damper:b=0.3 --hidden 1`` on SciPy's recording of the
    position alone (noise 0.01): the model follows the validation record (another multisine)
    within twice the noise, and its separable H's part in the measured position is the
    spring's k q^2 / 2 up to the scale and offset the data leave free (R^2 over the data's
    range of q), which a general H need not be."""
    _, train_rec, train, val, val_path = recordings
    model, _ = _part_with_hidden_momentum(
        cli, train, tmp_path / "st", "part", "--steps", "300", "--val-fraction", "0.2", "--keep", "best"
    )
    code, out, err = cli("rollout", "part", "--data", val_path, "--store", tmp_path / "st", "--json")
    assert code == 0, err
    metrics = json.loads(out.strip().splitlines()[-1])
    assert metrics["hidden_start_samples"] == 16
    assert metrics["simulation_rms"][0] < 0.02
    q = np.linspace(train_rec.states[:, 0].min(), train_rec.states[:, 0].max(), 41)
    potential = np.asarray(jax.vmap(model.hamiltonian)(jnp.stack([q, np.zeros_like(q)], 1).astype(np.float32)))
    assert r_squared(potential, (q**2)[:, None]) > 0.99


@pytest.mark.slow
def test_cascaded_tanks_lower_level_only(cli, tmp_path):
    """Cascaded tanks in volts (Torricelli outflows, overflow above 10 V), the lower level
    measured with noise 0.02 V, a general J(x) learned on (lower, hidden): the model follows a
    validation record of another input,
    better than the constant predictor by far, and its hidden coordinate tracks the upper level."""
    est, val = tanks(T=512, seed=0), tanks(T=512, seed=1)
    st = tmp_path / "st"
    code, _, err = cli(
        "train", "--data", est.write(tmp_path / "est.h5"), "--hidden", "1", "--structure", "general",
        "--horizon", "32", "--steps", "300", "--lr", "3e-3", "--width", "16", "--val-fraction", "0.2", "--keep", "best",
        "--store", st, "--name", "tanks", "--quiet",
    )  # fmt: skip
    assert code == 0, err
    predicted = tmp_path / "pred.h5"
    code, out, err = cli(
        "rollout", "tanks", "--data", val.write(tmp_path / "val.h5"), "--store", st, "--json", "--out", predicted
    )
    assert code == 0, err
    metrics = json.loads(out.strip().splitlines()[-1])
    assert metrics["simulation_rms"][0] < 0.25 * float(np.std(val.measured))
    with h5py.File(predicted) as f:
        y, h = h5.array(f, "states")[0, :, 0], h5.array(f, "hidden_states")[0, :, 0]
    assert r_squared(val.states[:, 0], np.column_stack([y, h])) > 0.8


def test_a_hidden_start_on_long_windows_is_fitted_on_their_first_steps_first(monkeypatch):
    """linear_start with hidden coordinates on windows over HIDDEN_START_HORIZON transitions fits
    its constants on their first HIDDEN_START_HORIZON transitions, then on the whole windows;
    on shorter windows, or without hidden coordinates, on the whole windows alone (the same
    calls as before: the same bytes)."""
    from phctl.training import _linear

    calls = []

    def recorded(model, windows, **_):
        calls.append((windows.horizon, windows.count))
        return model

    monkeypatch.setattr(_linear, "_constants_fitted", recorded)
    rng = np.random.default_rng(0)
    states = np.cumsum(rng.normal(scale=0.05, size=(1, 101, 1)), axis=1)
    controls = rng.normal(size=(1, 100, 1))
    steps = np.full((1, 100), 0.1)
    _linear.linear_start(_hidden_model(), make_windows(states, controls, steps, None, 70))
    assert calls == [(_linear.HIDDEN_START_HORIZON, 31), (70, 31)]  # the same windows, their first steps
    calls.clear()
    _linear.linear_start(_hidden_model(), make_windows(states, controls, steps, None, _linear.HIDDEN_START_HORIZON))
    assert calls == [(64, 37)]
    calls.clear()
    both = np.concatenate([states, states], axis=2)
    _linear.linear_start(
        PHNN(ModelForm(dissipation="constant").config(2, 1), key=jax.random.PRNGKey(0)),
        make_windows(both, controls, steps, None, 70),
    )
    assert calls == [(70, 31)]


@pytest.mark.slow  # about a minute on 2 cores: the start's fits on 128-step windows
def test_a_start_on_long_windows_finds_the_upper_tank_as_its_hidden_coordinate(cli, tmp_path):
    """The linear start of the cascaded tanks' model on the 128-step windows of a long record:
    from the init of seed 2, MINPACK's fit on those windows alone stopped at a start whose hidden
    coordinate mixed the two levels (an affine fit of the upper level by it, R^2 0.22), and the
    overflow's gate was then misplaced; fitted on their first 64 steps first, the hidden
    coordinate is the upper level up to an affine map, at its highest where the upper tank is at
    its top (where the gate belongs).
    The start alone: one training step at a negligible learning rate."""
    est = tanks(T=1024, seed=0)
    st = tmp_path / "st"
    code, _, err = cli(
        "train", "--data", est.write(tmp_path / "est.h5"), "--hidden", "1", "--structure", "general",
        "--overflow", "1", "--horizon", "128", "--width", "16", "--batch-size", "128", "--steps", "1",
        "--lr", "1e-12", "--seed", "2", "--val-fraction", "0.2", "--store", st, "--name", "tanks", "--quiet",
    )  # fmt: skip
    assert code == 0, err
    predicted = tmp_path / "pred.h5"
    code, _, err = cli("rollout", "tanks", "--data", tmp_path / "est.h5", "--store", st, "--out", predicted)
    assert code == 0, err
    with h5py.File(predicted) as f:
        hidden = h5.array(f, "hidden_states")[0, :, 0]
    assert r_squared(est.states[:, 0], hidden[:, None]) > 0.99
    top = est.states[:, 0] >= 9.99  # the upper tank at its top: the hidden coordinate at its highest
    assert hidden[top].min() > np.quantile(hidden, 0.9)


# --- velocities: a linkage recorded by its encoders alone ------------------------------------------


def test_difference_velocities_are_exact_for_a_parabola_and_unwrap_angles():
    """The linkage start's velocities from the positions: central differences, exact for a
    parabola inside a trajectory (one-sided, exact for a line, at its ends), and an angle's
    differences taken across its wrap at pi."""
    from phctl.training import difference_velocities

    t = np.arange(11) * 0.1
    q = np.stack([1.0 + 2.0 * t - 3.0 * t**2, np.mod(3.0 + 8.0 * t + np.pi, 2 * np.pi) - np.pi], -1)[None]
    v = difference_velocities(q, np.full((1, 10), 0.1), np.array([False, True]))
    np.testing.assert_allclose(v[0, 1:-1, 0], 2.0 - 6.0 * t[1:-1], rtol=0, atol=1e-12)
    np.testing.assert_allclose(v[0, [0, -1], 0], [2.0 - 3.0 * 0.1, 2.0 - 6.0 * 1.0 + 3.0 * 0.1], rtol=0, atol=1e-12)
    np.testing.assert_allclose(v[0, :, 1], 8.0, rtol=0, atol=1e-12)  # it wraps twice in the second
    assert np.sum(np.abs(np.diff(q[0, :, 1])) > np.pi) == 2
    # Ragged: a trajectory of 7 samples in padding of nonsense, and one of a single sample.
    ragged = np.concatenate([q, q, q])
    ragged[1, 7:], ragged[2, 1:] = 1e6, -1e6
    steps = np.full((3, 10), 0.1)
    steps[1, 6:], steps[2] = 0.0, 0.0
    w = difference_velocities(ragged, steps, np.array([False, True]))
    np.testing.assert_array_equal(w[0], v[0])
    np.testing.assert_array_equal(w[1, :6], v[0, :6])
    np.testing.assert_allclose(w[1, 6, 0], 2.0 - 6.0 * 0.6 + 3.0 * 0.1, rtol=0, atol=1e-12)  # its own last step
    np.testing.assert_allclose(w[1, 6, 1], 8.0, rtol=0, atol=1e-12)
    assert not w[1, 7:].any()
    assert not w[2].any()


def test_hidden_velocities_take_their_units_from_the_positions_differences():
    """The hidden velocities' units (``--units``) come from the measured positions' central
    differences, each trajectory's own samples (ragged here), not the scale 1 of other hidden
    coordinates: positions in millimetres give velocities in the hundreds."""
    from phctl.data import Trajectories
    from phctl.report import QUIET
    from phctl.workflows.training import with_difference_velocities, with_units

    t = np.arange(11) * 0.1
    states = np.zeros((2, 11, 1))
    states[0, :, 0], states[1, :7, 0] = 500.0 + 300.0 * t, -200.0 * t[:7]  # mm; the second 7 samples long
    data = Trajectories(states=states, controls=None, dt=0.1, lengths=np.array([11, 7]))
    both = with_difference_velocities(data, ())
    np.testing.assert_allclose(both.states[0, :, 1], 300.0, rtol=1e-12)
    np.testing.assert_allclose(both.states[1, :7, 1], -200.0, rtol=1e-12)
    assert not both.states[1, 7:].any()  # the padding stays zero
    states[0, :, 0] += 900.0 * t**2  # a velocity that varies: 300 to 2,100 mm/s
    config = ModelForm(hidden=1, velocities=True, mass="constant").config(1, 0)
    units = with_units(config, dataclasses.replace(data, states=states), None, "standardise", "x.h5", QUIET).units
    assert isinstance(units, Units)
    assert 100.0 < units.scale[1] < 2000.0  # not 1, as a hidden coordinate's of another kind


def test_hidden_velocities_are_the_models_own_velocities(x64):
    """``--velocities --mass configuration --hidden d``: the data are the d positions, the hidden
    coordinates their velocities, and the model's dq/dt is its hidden coordinates (to float64's
    rounding of M^-1 M v; no
    change of coordinates is free, unlike a hidden momentum's scale); any other count, or the
    diagonal mass, is refused."""
    from phctl.errors import UsageError

    config = ModelForm(hidden=2, velocities=True, mass="configuration", periodic="0,1").config(2, 2)
    assert (config.state_dim, config.measured_dim, config.canonical_mass) == (4, 2, True)
    model = PHNN(config, key=jax.random.PRNGKey(3))
    keys = jax.random.split(jax.random.PRNGKey(4), 2)
    xs, us = jax.random.normal(keys[0], (16, 4)), jax.random.normal(keys[1], (16, 2))
    rates = eqx.filter_jit(jax.vmap(model.vector_field))(xs, us)
    np.testing.assert_allclose(np.asarray(rates[:, :2]), np.asarray(xs[:, 2:]), rtol=1e-13, atol=1e-15)  # M^-1 (M v)
    y, u = jax.random.normal(keys[0], (16, 2)), jax.random.normal(keys[1], (15, 2))
    assert eqx.filter_jit(model.encode_hidden)(y, u).shape == (2,)
    with pytest.raises(UsageError, match="give hidden 2"):
        ModelForm(hidden=1, velocities=True, mass="configuration").config(2, 2)
    with pytest.raises(UsageError, match="mass constant or configuration"):
        ModelForm(hidden=2, velocities=True).config(2, 2)


@pytest.mark.slow  # the linkage start's programs and a configuration mass's training: 2-3 minutes on 2 cores
def test_an_arm_recorded_by_its_encoders_alone_learns_its_velocities(cli, tmp_path):
    """SciPy's two-link arm (parameters unlike the kind's and the benchmark's), its angles alone
    rounded by a 12-bit encoder: ``train --velocities --mass configuration --hidden 2`` (the
    linkage start on the angles' central differences) rolls out held-out runs under other
    torques whole within 0.03 rad of the true angles from its estimated start, and its hidden
    coordinates are the true velocities with no change of coordinates (within 0.05 rad/s over
    the first 0.5 s: 0.0081 rad and 0.025 rad/s when written; benchmarks/hidden_velocities.py
    measures 0.004-0.012 rad and 0.01-0.03 rad/s on its own arm)."""
    from helpers.reference_systems import write_h5
    from helpers.two_link import Arm, recording

    arm, dt = Arm(m1=1.1, m2=0.9, l1=0.7, lc1=0.3, lc2=0.4, I1=0.05, I2=0.04, b1=0.1, b2=0.06), 0.01
    x, u, _ = recording(arm, 12, 200, dt, seed=2)
    xt, ut, true = recording(arm, 3, 150, dt, seed=3)
    paths = {}
    for name, states, controls in (("train", x, u), ("held", xt, ut)):
        paths[name] = write_h5(tmp_path / f"{name}.h5", states[..., :2], controls, dt)
    st = tmp_path / "st"
    code, out, err = cli(
        "train", "--data", paths["train"], "--velocities", "--mass", "configuration", "--periodic", "0,1",
        "--hidden", "2", "--horizon", "64", "--steps", "50", "--val-fraction", "0.2", "--keep", "best",
        "--store", st, "--name", "arm", "-q",
    )  # fmt: skip
    assert code == 0, err
    predicted = tmp_path / "pred.h5"
    code, out, err = cli("rollout", "arm", "--data", paths["held"], "--store", st, "--json", "--out", predicted)
    assert code == 0, err
    metrics = json.loads(out.strip().splitlines()[-1])
    assert (metrics["hidden"], metrics["hidden_start_samples"]) == (2, 16)
    with h5py.File(predicted) as f:
        angles, velocities = h5.array(f, "states"), h5.array(f, "hidden_states")
    assert np.sqrt(np.mean((angles - true[..., :2]) ** 2)) < 0.03
    assert np.sqrt(np.mean((velocities[:, :51] - true[:, :51, 2:]) ** 2)) < 0.05


@pytest.mark.slow  # the linkage start's programs: about a minute on 2 cores
def test_a_linkage_kind_on_its_angles_alone_takes_the_velocities_form_and_its_mass(cli, tmp_path):
    """``--structure-of two-link-arm --hidden 2`` on a file of the arm's two angles (no
    velocities attribute: there are none): the kind's form in velocities (a configuration mass,
    its known input map, the velocities hidden) rather than its momenta's, so the start runs on
    the angles' differences, and with the torques' unit fixing the scale, M(q) itself is the
    true arm's within 5% at the visited configurations (3.3% after one step on
    tests/helpers/two_link.py's default arm, 16 runs of 200 steps)."""
    from helpers.reference_systems import write_h5
    from helpers.two_link import Arm, recording

    arm, dt = Arm(m1=1.1, m2=0.9, l1=0.7, lc1=0.3, lc2=0.4, I1=0.05, I2=0.04, b1=0.1, b2=0.06), 0.01
    x, u, _ = recording(arm, 12, 200, dt, seed=2)
    st = tmp_path / "st"
    code, out, err = cli(
        "train", "--data", write_h5(tmp_path / "angles.h5", x[..., :2], u, dt), "--structure-of", "two-link-arm",
        "--hidden", "2", "--horizon", "64", "--steps", "20", "--store", st, "-q",
    )  # fmt: skip
    assert code == 0, err
    model = load_model(open_store(st), out.split()[-1])
    assert (model.config.velocities, model.config.mass, model.hidden) == (True, "configuration", 2)
    q = x[..., :2].reshape(-1, 2)[::7]
    states = jnp.asarray(np.concatenate([q, np.zeros_like(q)], 1), jnp.float32)
    learned = np.asarray(eqx.filter_jit(jax.vmap(model.mass_matrix))(states), np.float64)
    error = np.linalg.norm(learned - arm.mass(q), axis=(1, 2)) / np.linalg.norm(arm.mass(q), axis=(1, 2))
    assert error.max() < 0.05, error.max()

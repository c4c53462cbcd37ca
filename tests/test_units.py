"""Units: the networks see standardised data, and the model stays port-Hamiltonian in the user's
units. A recording in other units (each coordinate by its own factor, time by 10) trains the
same model, whose predictions are the first model's in those units."""

import json

import equinox as eqx
import h5py
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import h5, power_rounding, power_violation, rounding
from helpers.models import load_phnn
from helpers.scripts import cold, last_json, run_script
from scipy.integrate import solve_ivp

from phctl.io.store import Store
from phctl.models import PHNN, PHNNConfig, UnitArrays, Units, trainable_filter, units_of


def oscillator(t, x):  # a damped, driven-free oscillator of mass 1: dq = p, dp = -3 q - 0.4 p
    q, p = x
    return [p, -3.0 * q - 0.4 * p]


def recording(path, factors=(1.0, 1.0), time_factor=1.0, rhs=oscillator, seed=0):
    """4 scipy trajectories of 100 samples (dt 0.05) of ``rhs`` from uniform starts in [-1, 1],
    then each coordinate multiplied by its factor and time by time_factor."""
    rng = np.random.default_rng(seed)
    dt, t = 0.05, np.arange(100) * 0.05
    states = np.stack(
        [solve_ivp(rhs, (0, t[-1]), rng.uniform(-1, 1, len(factors)), t_eval=t, rtol=1e-10, atol=1e-12).y.T
         for _ in range(4)]
    )  # fmt: skip
    with h5py.File(path, "w") as f:
        f["states"] = states * np.asarray(factors)
        f.attrs["dt"] = dt * time_factor


def test_a_model_with_units_is_port_hamiltonian_in_the_users_units(x64):
    J = np.array([[0.0, 1.0], [-1.0, 0.0]])
    units = Units((3.0, -40.0), (0.02, 250.0), (7.0,), 0.3, 11.0)
    config = PHNNConfig(2, 1, input="mlp", units=units)
    model = jax.tree_util.tree_map(
        lambda a: a.astype(jnp.float64) if isinstance(a, jax.Array) else a, PHNN(config, key=jax.random.PRNGKey(1))
    )
    rng = np.random.default_rng(0)
    for _ in range(10):
        x = jnp.asarray(rng.normal(size=2) * np.array([0.02, 250.0]) + np.array([3.0, -40.0]))
        u = jnp.asarray(rng.normal(size=1) * 7.0)
        np.testing.assert_array_equal(model.structure(x), J)  # the user's J, exactly
        R = np.asarray(model.dissipation(x))
        np.testing.assert_array_equal(R, R.T)
        assert np.linalg.eigvalsh(R).min() >= -rounding(np.float64, np.abs(R).sum(), terms=2)
        assert power_violation(model, x, u) <= power_rounding(model, x, u)


@pytest.mark.slow  # 10 s; test_auto_standardises... checks units stored or not through the CLI in the default run
def test_units_are_stored_and_hashed_with_the_model(cli, tmp_path):
    recording(tmp_path / "d.h5", factors=(100.0, 250.0))
    store = tmp_path / "store"
    code, out, err = cli("train", "--data", tmp_path / "d.h5", "--steps", "20", "--store", store, "-q")
    assert code == 0, err
    digest = out.split()[-1]
    model = load_phnn(Store(store), digest)
    units = units_of(model)
    assert units is not None
    with h5py.File(tmp_path / "d.h5") as f:
        states = h5.array(f, "states")
    np.testing.assert_allclose(units.scale, np.std(states.reshape(-1, 2), 0))
    code, out, err = cli(
        "train", "--data", tmp_path / "d.h5", "--steps", "20", "--store", store, "-q", "--units", "raw"
    )
    assert code == 0, err
    assert out.split()[-1] != digest
    assert units_of(load_phnn(Store(store), out.split()[-1])) is None
    assert "units" not in json.loads(cli("store", "show", out.split()[-1], "--store", store)[1])["config"]


@pytest.mark.parametrize(
    ("factors", "time_factor"),
    [
        ((37.0, 0.02), 10.0),
        # 15 s each on 2 cores; the first case covers the same path in the default run
        pytest.param((1e-3, 1e3), 1.0, marks=pytest.mark.slow),
        pytest.param((250.0, 250.0), 0.1, marks=pytest.mark.slow),
    ],
)
def test_other_units_train_the_same_model(cli, tmp_path, factors, time_factor):
    """In float64 the standardised training problem is the same whatever the units, so the
    predictions in the other units are the first predictions times the factors."""
    recording(tmp_path / "a.h5")
    recording(tmp_path / "b.h5", factors, time_factor)
    store = tmp_path / "store"
    runs = {}
    for name in ("a", "b"):
        args = ("train", "--data", tmp_path / f"{name}.h5", "--steps", "150", "--x64", "--units", "standardise")
        args = (*args, "--store", store, "-q")
        code, out, err = cli(*args)
        assert code == 0, err
        digest = out.split()[-1]
        code, out, err = cli(
            "rollout", digest, "--data", tmp_path / f"{name}.h5", "--store", store, "--json",
            "--out", tmp_path / f"p{name}.h5",
        )  # fmt: skip
        assert code == 0, err
        runs[name] = json.loads(out)
        shown = json.loads(cli("store", "show", digest, "--store", store)[1])
        runs[name]["train_one_step_share"] = shown["provenance"]["losses"]["train_one_step_share"]
    with h5py.File(tmp_path / "pa.h5") as a, h5py.File(tmp_path / "pb.h5") as b:
        np.testing.assert_allclose(
            h5.array(b, "states"), h5.array(a, "states") * np.asarray(factors), rtol=1e-7, atol=0
        )
    # Each coordinate over its spread in the data: the share is the same whatever the factors.
    for key in ("one_step_share", "rollout_share", "train_one_step_share"):
        assert runs["b"][key] == pytest.approx(runs["a"][key], rel=1e-6), key
    # With one factor for every coordinate the Euclidean figures scale with it too, so their
    # ratios to the identity predictor's stay put.
    if factors[0] == factors[1]:
        for key in ("one_step_error", "rollout_error"):
            assert runs["b"][key] / runs["b"]["identity_one_step_error"] == pytest.approx(
                runs["a"][key] / runs["a"]["identity_one_step_error"], rel=1e-6
            )


def _pair(t, x):  # two damped oscillators (k 3 and 1.5) joined through C[1, 2] = 0.6
    q1, p1, q2, p2 = x
    return [p1, -3.0 * q1 - 0.4 * p1 + 0.6 * 1.5 * q2, p2 - 0.6 * p1, -1.5 * q2 - 0.2 * p2]


def _second(t, x):
    q, p = x
    return [p, -1.5 * q - 0.2 * p]


@pytest.mark.slow  # 93 s on 2 cores (four float64 trains, each compiled anew for its units)
def test_train_fit_coupling_and_rollout_of_a_composite_do_not_depend_on_the_units(cli, tmp_path):
    """The whole pipeline through the CLI, in float64, on scipy data: two parts trained, C fitted
    from 4 composite transitions and the composite rolled out, once as recorded and once with each
    coordinate by its own factor (1e-3 to 740) and time by 10. f_q f_p is alike for both parts, so
    the composite has one energy unit and C in the new units is S C S / (f_q f_p). Every units-free
    figure (the shares, the identifiability margin) must agree."""
    factors, tau = np.array([37.0, 0.02, 1e-3, 740.0]), 10.0
    runs = {}
    for name, f, t in (("a", np.ones(4), 1.0), ("b", factors, tau)):
        d = tmp_path / name
        d.mkdir()
        store = d / "store"
        recording(d / "p1.h5", f[:2], t, seed=1)
        recording(d / "p2.h5", f[2:], t, rhs=_second, seed=2)
        recording(d / "pair.h5", f, t, rhs=_pair, seed=3)
        parts, shown = [], []
        for part in ("p1", "p2"):
            code, out, err = cli(
                "train", "--data", d / f"{part}.h5", "--steps", "150", "--x64", "--units", "standardise",
                "--store", store, "-q",
            )  # fmt: skip
            assert code == 0, err
            parts.append(out.split()[-1])
            shown.append(json.loads(cli("store", "show", parts[-1], "--store", store)[1])["provenance"])
        code, out, err = cli(
            "fit-coupling", *parts, "--data", d / "pair.h5", "--x64", "--out", d / "C.npy", "--store", store, "-q"
        )
        assert code == 0, err
        code, out, err = cli("rollout", out.split()[-1], "--data", d / "pair.h5", "--store", store, "--json")
        assert code == 0, err
        runs[name] = (shown, np.load(d / "C.npy"), json.loads(out))
    (shown_a, C_a, rollout_a), (shown_b, C_b, rollout_b) = runs["a"], runs["b"]
    for a, b in zip(shown_a, shown_b):
        share = "train_one_step_share"
        assert b["losses"][share] == pytest.approx(a["losses"][share], rel=1e-6)
        assert b["identifiability"]["margin"] == pytest.approx(a["identifiability"]["margin"], rel=1e-6)
    S = np.diag(factors)
    expected = S @ C_a @ S / (factors[0] * factors[1])
    np.testing.assert_allclose(C_b, expected, rtol=1e-6, atol=1e-9 * np.abs(expected).max())
    for key in ("one_step_share", "rollout_share"):
        assert rollout_b[key] == pytest.approx(rollout_a[key], rel=1e-6), key
    assert rollout_a["one_step_share"] < 0.5  # and the composite learned something


@pytest.mark.slow
def test_a_constant_coordinate_keeps_scale_one_and_says_so(cli, tmp_path):
    recording(tmp_path / "d.h5")
    with h5py.File(tmp_path / "d.h5", "a") as f:
        states = h5.array(f, "states")
        del f["states"]
        f["states"] = np.concatenate([states, np.full(states.shape[:2] + (2,), 5.0)], axis=2)
    store = tmp_path / "store"
    code, out, err = cli(
        "train", "--data", tmp_path / "d.h5", "--steps", "10", "--store", store, "--units", "standardise"
    )
    assert code == 0, err
    assert "state coordinate(s) 2, 3 do not vary in the training data; they keep scale 1" in err
    units = units_of(load_phnn(Store(store), out.split()[-1]))
    assert units is not None
    assert units.scale[2:] == (1.0, 1.0)


def test_units_round_trip_through_the_store_outside_the_payload(tmp_path):
    """A model with units: its units are in the header's config, not in the payload (which is
    the same bytes as its twin's without units, so models stored before keep their bytes); it
    loads with the same units and predicts bit for bit as before it was stored."""
    from phctl.io.models import decode, encode_phnn, load_model

    units = Units((3.0, -40.0), (0.02, 250.0), (7.0,), 0.3, 11.0)
    model = PHNN(PHNNConfig(2, 1, input="mlp", units=units), key=jax.random.PRNGKey(1))
    twin = PHNN(PHNNConfig(2, 1, input="mlp"), key=jax.random.PRNGKey(1))
    header, payload = decode(encode_phnn(model, {}))
    assert payload == decode(encode_phnn(twin, {}))[1]
    stored = header["config"]["units"]
    assert stored["scale"] == [0.019999999552965164, 250.0]  # float32 values, as the model holds them
    store = Store(tmp_path / "store")
    loaded = load_model(store, store.put(encode_phnn(model, {})))
    assert units_of(loaded) == units_of(model)
    assert loaded.config == model.config
    x, u = jnp.array([3.01, -100.0]), jnp.array([5.0])
    np.testing.assert_array_equal(loaded.vector_field(x, u), model.vector_field(x, u))
    np.testing.assert_array_equal(loaded.hamiltonian(x), model.hamiltonian(x))
    with pytest.raises(AttributeError, match="units_of"):
        _ = model.config.units.scale  # pyright: ignore[reportOptionalMemberAccess]


@pytest.mark.slow
def test_a_recording_in_other_units_reuses_every_program(tmp_path):
    """The units are arrays of the model, not constants of its programs: after train and rollout
    on one recording in pixels, the same on another recording of the same shapes in other
    units (a new model) compiles nothing, in one process. Before, each compiled everything again."""
    recording(tmp_path / "a.h5", (100.0, 250.0))
    recording(tmp_path / "b.h5", (37.0, 900.0), 10.0, seed=1)
    store, commands = tmp_path / "store", []
    for name in ("a", "b"):
        data = tmp_path / f"{name}.h5"
        commands += ["++", "train", "--data", data, "--steps", "20", "--store", store, "--name", name, "-q"]
        commands += ["++", "rollout", name, "--data", data, "--store", store, "--json"]
    p = run_script("count_compiles.py", *commands[1:], env=cold())
    result = last_json(p)
    assert result["codes"] == [0, 0, 0, 0], p.stderr[-2000:]
    first, second = result["per_command"][:2], result["per_command"][2:]
    assert {"jit(_init_program)", "jit(_block)", "jit(rollout_program)"} <= set(first[0] + first[1]), first
    assert second == [[], []], second
    stored = [units_of(load_phnn(Store(store), Store(store).resolve(name))) for name in ("a", "b")]
    assert stored[0] is not None
    assert stored[1] is not None
    assert stored[0].scale != stored[1].scale  # two models, each in its own units


@pytest.mark.slow
def test_auto_standardises_values_far_from_order_one_and_leaves_the_rest(cli, tmp_path):
    """Data of order one (the paper's) train as they always did; values in the hundreds, or a time
    scale far from one, are standardised, with a note."""
    store = tmp_path / "store"
    for name, factors, standardised in (("one", (1.0, 1.0), False), ("pixels", (100.0, 250.0), True)):
        recording(tmp_path / f"{name}.h5", factors)
        args = ("train", "--data", tmp_path / f"{name}.h5", "--steps", "5", "--store", store, "--no-quadratic")
        code, out, err = cli(*args)  # --no-quadratic: what units auto chooses, without the linear start
        assert code == 0, err
        assert (units_of(load_phnn(Store(store), out.split()[-1])) is not None) is standardised, name
        assert ("the networks see them standardised" in err) is standardised, name
    # A time scale far from one, values of order one: the same rule, without training.
    from phctl.io.hdf5 import read_trajectories
    from phctl.workflows.training import needs_units

    recording(tmp_path / "slow.h5", (1.0, 1.0), 100.0)
    slow = read_trajectories(tmp_path / "slow.h5")
    states = slow.states.reshape(-1, 2)
    rates = (np.diff(slow.states, axis=1) / slow.dt).reshape(-1, 2)
    units, _ = Units.of_data(states, rates, None, np.array([[0.0, 1.0], [-1.0, 0.0]]))
    assert units.time_scale > 10
    assert needs_units(states, units)


def test_the_standardised_structure_is_of_order_one():
    """Units.of_data: z has mean 0 and std 1, and tau E S^-1 J S^-1 has entries of geometric mean 1."""
    rng = np.random.default_rng(3)
    states = rng.normal(size=(500, 4)) * np.array([300.0, 0.01, 2.0, 50.0]) + np.array([1e3, 0, -5, 0])
    rates = rng.normal(size=(499, 4)) * np.array([30.0, 0.5, 1.0, 5.0])
    J = np.zeros((4, 4))
    J[0, 2], J[1, 3] = 1.0, 2.5
    J -= J.T
    units, constant = Units.of_data(states, rates, None, J)
    assert constant == ()
    s = np.asarray(units.scale)
    z = (states - np.asarray(units.center)) / s
    np.testing.assert_allclose(z.mean(0), 0, atol=1e-12)
    np.testing.assert_allclose(z.std(0), 1, rtol=1e-12)
    Jz = units.time_scale * units.energy_scale * J / np.outer(s, s)
    assert np.exp(np.mean(np.log(np.abs(Jz[J != 0])))) == pytest.approx(1.0, rel=1e-12)
    assert units.time_scale == pytest.approx(np.exp(np.mean(np.log(s / rates.std(0)))), rel=1e-12)


def _in_other_units(model, factors, time_factor):
    """The same model in units where its coordinates are ``factors`` times larger and time
    ``time_factor`` times: z, and so every network, unchanged; H times f_q f_p / time_factor."""
    units = units_of(model)
    assert units is not None
    f = np.asarray(factors)
    other = Units(
        tuple(np.asarray(units.center) * f),
        tuple(np.asarray(units.scale) * f),
        units.control_scale,
        units.time_scale * time_factor,
        units.energy_scale * float(np.prod(f)) / time_factor,
    )
    return eqx.tree_at(lambda m: m.units, model, UnitArrays.of(other, model.units.scale.dtype))


def _random_model(seed, center, scale):
    """A float64 PHNN with units whose every parameter is drawn (the last layers too), J kept."""
    config = PHNNConfig(2, 0, width=8, depth=1, dissipation="constant", units=Units(center, scale, (), 0.7, 1.3))

    @eqx.filter_jit
    def draw(key):
        model = jax.tree_util.tree_map(
            lambda a: a.astype(jnp.float64) if eqx.is_inexact_array(a) else a, PHNN(config, key=key)
        )
        params, static = eqx.partition(model, trainable_filter(model))
        leaves, tree = jax.tree_util.tree_flatten(params)
        keys = jax.random.split(jax.random.fold_in(key, 1), len(leaves))
        leaves = [a + 0.3 * jax.random.normal(k, a.shape, a.dtype) for a, k in zip(leaves, keys)]
        return eqx.combine(jax.tree_util.tree_unflatten(tree, leaves), static)

    return draw(jax.random.PRNGKey(seed))


@pytest.mark.slow
def test_fit_coupling_and_the_bound_do_not_depend_on_the_units(x64):
    """Each coordinate times its own factor (1e-3 to 1e3) and time times 10: C fitted from the
    same noisy transitions is S C S / (time factor x energy factor), and the bound's figures
    scale together, so measured / bound is unchanged. Without the weights neither holds."""
    from phctl.bound import composite_error_bound
    from phctl.coupling import coupling_scale, estimate_coupling
    from phctl.integrate import rk4_step
    from phctl.systems.composite import Composite

    parts = [_random_model(0, (0.2, -0.1), (1.0, 2.0)), _random_model(1, (0.0, 0.3), (0.5, 1.5))]
    # f_q f_p alike for both parts (0.74): one energy unit for the whole composite, so C stays skew
    factors, tau = np.array([37.0, 0.02, 1e-3, 740.0]), 10.0
    other = [_in_other_units(p, factors[2 * i : 2 * i + 2], tau) for i, p in enumerate(parts)]
    kappa = 0.74 / tau
    C = np.zeros((4, 4))
    C[0, 3], C[1, 2] = 0.8, -0.5
    C = C - C.T
    true = Composite(parts, C)
    rng = np.random.default_rng(0)
    x = rng.normal(size=(12, 4)) * np.array([1.0, 2.0, 0.5, 1.5])
    u = np.zeros((12, 0))
    dt = 0.05
    xn = np.asarray(eqx.filter_jit(jax.vmap(lambda a, b: rk4_step(true.vector_field, a, b, dt)))(x, u))
    xn = xn + 1e-3 * rng.normal(size=xn.shape) * np.array([1.0, 2.0, 0.5, 1.5])  # inconsistent: the weights matter
    S = np.diag(factors)

    fitted = estimate_coupling(parts, x, u, xn, dt)
    fitted_other = estimate_coupling(other, x * factors, u, xn * factors, dt * tau)
    expected = S @ fitted @ S / (tau * kappa)
    np.testing.assert_allclose(fitted_other, expected, rtol=1e-6, atol=1e-9 * np.abs(expected).max())
    raw = estimate_coupling(other, x * factors, u, xn * factors, dt * tau, scale=np.ones(4))
    assert np.abs(raw - expected).max() > 1e-4 * np.abs(expected).max()  # unweighted, the units decide

    learned, learned_other = Composite(parts, fitted), Composite(other, fitted_other)
    true_other = Composite(other, S @ C @ S / (tau * kappa))
    a = composite_error_bound(true, learned, x, u, scale=coupling_scale(parts, x))
    b = composite_error_bound(true_other, learned_other, x * factors, u, scale=coupling_scale(other, x * factors))
    for key in ("measured_error", "bound", "subsystem_term", "coupling_term", "gradient_term"):
        assert b[key] * tau == pytest.approx(a[key], rel=1e-6), key
    euclid_a = composite_error_bound(true, learned, x, u)
    euclid_b = composite_error_bound(true_other, learned_other, x * factors, u)
    ratio_a = euclid_a["measured_error"] / euclid_a["bound"]
    assert euclid_b["measured_error"] / euclid_b["bound"] != pytest.approx(ratio_a, rel=1e-2)


@pytest.mark.slow
def test_a_state_dependent_term_does_not_depend_on_the_units(x64):
    """C_phi(x) fitted in units (the network sees z, the loss weighs each coordinate over its
    scale): the same Adam steps on other units give S C_phi S / (tau kappa) at the same states.
    Without units the fit moves with them."""
    from phctl.coupling import fit_state_coupling, state_coupling_units
    from phctl.integrate import rk4_step
    from phctl.systems.composite import Composite
    from phctl.training import TrainOptions

    parts = [_random_model(0, (0.2, -0.1), (1.0, 2.0)), _random_model(1, (0.0, 0.3), (0.5, 1.5))]
    factors, tau = np.array([37.0, 0.02, 1e-3, 740.0]), 10.0  # f_q f_p alike (0.74): one energy unit
    other = [_in_other_units(p, factors[2 * i : 2 * i + 2], tau) for i, p in enumerate(parts)]
    C = np.zeros((4, 4))
    C[0, 3], C[1, 2] = 0.8, -0.5
    C = C - C.T
    rng = np.random.default_rng(0)
    x = rng.normal(size=(24, 4)) * np.array([1.0, 2.0, 0.5, 1.5])
    u, dt = np.zeros((24, 0)), 0.05
    xn = np.asarray(eqx.filter_jit(jax.vmap(lambda a, b: rk4_step(Composite(parts, C).vector_field, a, b, dt)))(x, u))
    options = TrainOptions(steps=25, batch_size=8, learning_rate=1e-2, seed=0)
    S = np.diag(factors)

    def fitted(models, f, scaled):
        units = state_coupling_units(models, x * f) if scaled else None
        composite = fit_state_coupling(models, (x * f, u, xn * f), dt * (tau if f is factors else 1.0),
                                       options=options, width=8, depth=1, units=units)  # fmt: skip
        term = composite.state_coupling
        assert term is not None
        return np.stack([np.asarray(term.dense(jnp.asarray(xi * f))) for xi in x[:5]])

    a, b = fitted(parts, np.ones(4), True), fitted(other, factors, True)
    expected = S @ a @ S / 0.74  # S C S / (tau kappa), tau kappa = f_q f_p
    assert np.abs(a).max() > 1e-2  # the term learned something
    np.testing.assert_allclose(b, expected, rtol=1e-6, atol=1e-9 * np.abs(expected).max())
    raw = fitted(other, factors, False)  # the network on the raw state, the loss unweighted
    assert np.abs(raw - expected).max() > 1e-3 * np.abs(expected).max()


def test_the_identifiability_check_does_not_depend_on_the_units(x64):
    """The same model in other units (one factor per coordinate, time x10): the same free
    directions and the same margin, as the check runs in the standardised units."""
    from phctl.models import check_model

    model = _random_model(3, (0.2, -0.1), (1.0, 2.0))
    factors, tau = np.array([1e3, 1e-3]), 10.0
    other = _in_other_units(model, factors, tau)
    states = np.random.default_rng(1).normal(size=(50, 2)) * np.array([1.0, 2.0])
    (a, _), (b, _) = check_model(model, states), check_model(other, states * factors)
    assert (a.free_directions, a.unknowns) == (b.free_directions, b.unknowns)
    assert a.margin is not None
    assert b.margin is not None
    assert b.margin == pytest.approx(a.margin, rel=1e-9)

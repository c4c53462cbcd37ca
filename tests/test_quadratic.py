"""`--quadratic`: H = (z - c)^T L L^T (z - c) / 2 + MLP(z), started at the data's best linear
port-Hamiltonian model by Levenberg-Marquardt (phctl.training.linear_start)."""

import json
from typing import Any

import equinox as eqx
import h5py
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import h5, power_rounding, power_violation
from helpers.reference_systems import simulate, sine_forces
from scipy.integrate import solve_ivp

from phctl.models import PHNN, PHNNConfig, Units
from phctl.systems import Composite, SpringMassDamper, check_coupling
from phctl.training import init_model, make_windows


def _random_quadratic(model: PHNN, seed: int) -> PHNN:
    rng = np.random.default_rng(seed)
    n = model.state_dim
    return eqx.tree_at(
        lambda m: (m.quadratic_factor, m.quadratic_center),
        model,
        (jnp.asarray(rng.normal(size=(n, n))), jnp.asarray(rng.normal(size=n))),
    )


def test_the_energy_is_the_network_plus_a_psd_quadratic_in_the_standardised_state(x64):
    units = Units(center=(3.0, -1.0), scale=(100.0, 250.0), control_scale=(1.0,), time_scale=0.4, energy_scale=7.0)
    config = PHNNConfig(2, 1, quadratic=True, units=units)
    model = _random_quadratic(PHNN(config, key=jax.random.PRNGKey(0)), 1)
    plain = PHNN(PHNNConfig(2, 1, units=units, quadratic=False), key=jax.random.PRNGKey(0))  # the same networks
    L = np.tril(np.asarray(model.quadratic_factor))
    c = np.asarray(model.quadratic_center)
    for x in np.random.default_rng(2).normal(scale=300, size=(10, 2)):
        z = (x - np.asarray(units.center)) / np.asarray(units.scale)
        expected = float(plain.hamiltonian(jnp.asarray(x))) + 7.0 * 0.5 * (z - c) @ L @ L.T @ (z - c)
        np.testing.assert_allclose(float(model.hamiltonian(jnp.asarray(x))), expected, rtol=1e-12)
    assert np.linalg.eigvalsh(L @ L.T).min() >= 0  # Q = L L^T
    assert "quadratic" not in PHNNConfig(2, 1, quadratic=False).to_json()  # models of before keep their hashes
    assert PHNNConfig(2, 1).to_json()["quadratic"] is True  # the default


def test_a_stored_model_of_before_loads_without_a_quadratic(tmp_path):
    """A config stored without the field (every model from before it was the default) means
    quadratic=False, now that the default is True; a quadratic model round-trips as one."""
    from phctl.io.models import encode_phnn, load_model, read_header
    from phctl.io.store import Store

    store = Store(tmp_path / "store")
    for quadratic in (False, True):
        model = PHNN(PHNNConfig(2, 1, quadratic=quadratic), key=jax.random.PRNGKey(0))
        digest = store.put(encode_phnn(model, {}))
        assert ("quadratic" in read_header(store, digest)["config"]) is quadratic
        loaded = load_model(store, digest)
        assert loaded.config.quadratic is quadratic
        x = jnp.asarray([0.3, -0.2])
        assert float(loaded.hamiltonian(x)) == float(model.hamiltonian(x))


def test_angles_stay_periodic_and_a_separable_energy_separable(x64):
    angle = _random_quadratic(PHNN(PHNNConfig(2, 0, quadratic=True, periodic="0"), key=jax.random.PRNGKey(3)), 4)
    x = jnp.asarray([0.3, -0.7])
    shifted = x.at[0].add(2 * np.pi)
    np.testing.assert_allclose(float(angle.hamiltonian(shifted)), float(angle.hamiltonian(x)), rtol=1e-12)
    separable = PHNNConfig(4, 0, quadratic=True, hamiltonian="separable")
    model = _random_quadratic(PHNN(separable, key=jax.random.PRNGKey(5)), 6)
    hessian = np.asarray(jax.hessian(model.hamiltonian)(jnp.asarray([0.1, -0.2, 0.3, 0.4])))
    np.testing.assert_array_equal(hessian[:2, 2:], 0.0)  # no (q, p) cross terms, exactly


def test_a_quadratic_part_composes_and_stays_passive(x64):
    part = _random_quadratic(PHNN(PHNNConfig(2, 1, quadratic=True), key=jax.random.PRNGKey(7)), 8)
    C = np.zeros((4, 4))
    C[1, 2], C[2, 1] = 1.0, -1.0
    check_coupling(C, (2, 2))
    composite = Composite([part, SpringMassDamper(1.0, 1.2, 0.5)], C)
    rng = np.random.default_rng(9)
    for _ in range(20):
        x, u = jnp.asarray(rng.normal(size=4)), jnp.asarray(rng.normal(size=2))
        assert power_violation(composite, x, u) <= power_rounding(composite, x, u)


@pytest.mark.parametrize(
    "options",
    [
        {
            "units": Units(
                center=(3.0, -1.0, 0.0, 2.0),
                scale=(100.0, 250.0, 0.5, 4.0),
                control_scale=(3.0,),
                time_scale=0.4,
                energy_scale=7.0,
            )
        },
        {"hamiltonian": "separable", "dissipation": "constant", "input": "constant"},
        {"periodic": "0"},
        {"velocities": True},
    ],
)
def test_the_start_fits_a_model_whose_zeroed_networks_are_constants_exactly(x64, options):
    """linear_start fits the model with each network replaced by its constant output (no network
    to differentiate through): exactly the model's vector field while the last weights are zero.
    Then the fitted constants go back into the networks' last biases."""
    from phctl.training._linear import _as_constants, _free, _last_weights

    model = _random_quadratic(PHNN(PHNNConfig(4, 1, quadratic=True, **options), key=jax.random.PRNGKey(1)), 2)
    model = eqx.tree_at(_last_weights, model, replace_fn=jnp.zeros_like)
    rng = np.random.default_rng(3)
    free = [jnp.asarray(rng.normal(size=leaf.shape)) for leaf in _free(model)]  # R, G constants not zero
    model = eqx.tree_at(_free, model, free)
    constants = _as_constants(model)
    assert not any(
        isinstance(leaf, eqx.nn.MLP)
        for leaf in jax.tree_util.tree_leaves(constants, is_leaf=lambda m: isinstance(m, eqx.nn.MLP))
    )
    for _ in range(5):
        x, u = jnp.asarray(rng.normal(scale=3.0, size=4)), jnp.asarray(rng.normal(size=1))
        np.testing.assert_allclose(
            np.asarray(constants.vector_field(x, u)), np.asarray(model.vector_field(x, u)), rtol=1e-12, atol=1e-12
        )
    # What Levenberg-Marquardt fits in the constants goes back to the networks' last biases.
    fitted = eqx.tree_at(_free, constants, [jnp.asarray(rng.normal(size=leaf.shape)) for leaf in _free(constants)])
    back = eqx.tree_at(_free, model, _free(fitted))
    np.testing.assert_allclose(
        np.asarray(back.vector_field(x, u)), np.asarray(fitted.vector_field(x, u)), rtol=1e-12, atol=1e-12
    )
    assert not np.allclose(np.asarray(back.vector_field(x, u)), np.asarray(model.vector_field(x, u)))


def _linear_field(x, u):
    """A forced spring-mass-damper in sensor units: q in px (x100), p in px/s; k = 4, b = 0.3."""
    q, p = x[..., 0] / 100.0, x[..., 1] / 100.0
    return np.stack([p * 100.0, (-4.0 * q - 0.3 * p + u[..., 0]) * 100.0], axis=-1)


@pytest.fixture(scope="module")
def linear_start():
    """Noise-free scipy data of _linear_field in the hundreds, with inputs, and the quadratic
    model started on their 16-step windows (float64): (model, windows)."""
    with jax.enable_x64(True):
        dt, rng = 0.05, np.random.default_rng(0)
        u = sine_forces(rng, 4, 60, dt, [0], 1)
        states = simulate(_linear_field, rng.uniform(-150, 150, (4, 2)), u, dt)
        rates = np.diff(states, axis=1).reshape(-1, 2) / dt
        J = np.array([[0.0, 1.0], [-1.0, 0.0]])
        units, _ = Units.of_data(states.reshape(-1, 2), rates, u.reshape(-1, 1), J)
        windows = make_windows(states, u, np.full((4, 60), dt), None, 16, stride=4)
        return init_model(PHNNConfig(2, 1, quadratic=True, units=units), 0, data=windows), windows


def test_the_linear_start_recovers_a_linear_system_in_sensor_units(x64, linear_start):
    """Before any Adam step, the model's vector field is the true linear one (A and the input
    column) to 1e-6 relative."""
    model, _ = linear_start
    jacobian = eqx.filter_jit(jax.jacfwd(lambda y: model.vector_field(y, jnp.zeros(1))))
    A_true = np.array([[0.0, 1.0], [-4.0, -0.3]])
    for x in np.random.default_rng(1).uniform(-150, 150, (5, 2)):
        np.testing.assert_allclose(np.asarray(jacobian(jnp.asarray(x))), A_true, atol=1e-6 * 4)
    np.testing.assert_allclose(np.asarray(model.input_matrix(jnp.zeros(2)))[:, 0], [0.0, 100.0], atol=1e-4)


def _recording(path, samples: int, seed: int = 0):
    """One recording as a camera gives it: positions in whole pixels (1% of the amplitude),
    central-difference velocities; a lightly damped oscillator at 30 Hz (scipy)."""
    hz = 30.0
    t = np.arange(samples + 2) / hz
    sol = solve_ivp(lambda _, x: [x[1], -4.0 * x[0] - 0.1 * x[1]], (0, t[-1]), [1.0, 0.0], t_eval=t, rtol=1e-10)
    q = np.round(sol.y[0] * 100.0)
    states = np.stack([q[1:-1], (q[2:] - q[:-2]) * hz / 2], axis=1)
    with h5py.File(path, "w") as f:
        f["states"] = states[None]
        f.attrs["dt"] = 1.0 / hz
    return states


@pytest.fixture(scope="module")
def pixels(tmp_path_factory):
    work = tmp_path_factory.mktemp("pixels")
    states = _recording(work / "all.h5", 600)
    for name, part in (("train", states[:480]), ("test", states[479:])):
        with h5py.File(work / f"{name}.h5", "w") as f:
            f["states"] = part[None]
            f.attrs["dt"] = 1.0 / 30.0
    return work


def _rollout_rms(cli, work, flags) -> float:
    store = ("--store", work / "store")
    code, out, err = cli("train", "--data", work / "train.h5", "--steps", "300", *store, "-q", *flags)
    assert code == 0, err
    provenance = json.loads(cli("store", "show", out.split()[-1], *store)[1])["provenance"]
    check = provenance["linear_start"]
    assert check["kept"] in ("start", "trained")
    assert check["horizon"] == 16
    assert np.isfinite(check["window_error_start"])
    assert np.isfinite(check["window_error_trained"])
    pred = work / f"pred{len(flags)}.h5"
    code, _, err = cli("rollout", out.split()[-1], "--data", work / "test.h5", *store, "--out", pred)
    assert code == 0, err
    with h5py.File(pred) as f, h5py.File(work / "test.h5") as g:
        return float(np.sqrt(np.mean((h5.array(f, "states")[0, :, 0] - h5.array(g, "states")[0, :, 0]) ** 2)))


@pytest.mark.slow  # 20-45 s (its own Levenberg-Marquardt compile); the library tests above run by default
def test_cli_quadratic_rolls_out_a_pixel_recording(cli, pixels):
    """One noisy recording in pixels, 300 Adam steps: the quadratic model's rollout over the test
    fifth is within a few pixels (of an amplitude of about 80)."""
    assert _rollout_rms(cli, pixels, ["--quadratic"]) < 5.0  # without --quadratic: 30 px (300 steps)


def test_training_that_makes_the_windows_worse_keeps_the_linear_start(x64, linear_start):
    """The check after training: a model worse than its start over the start's windows is
    replaced by the start (and its figures are the start's); one as good is kept."""
    from types import SimpleNamespace

    from phctl.data import Trajectories
    from phctl.training import FitResult
    from phctl.workflows.training import _figures, _report_inputs

    start, windows = linear_start
    data = Trajectories(np.asarray(windows.states), np.asarray(windows.controls), 0.05)
    job: Any = SimpleNamespace(train_data=data, config=start.config, x64=True)
    worse = eqx.tree_at(lambda m: m.quadratic_center, start, start.quadratic_center + 0.5)
    results = [FitResult(worse, []), FitResult(start, [])]
    (kept, same), figures = _figures(job, results, ([start, start], windows), _report_inputs(job, windows))
    assert kept.model is start
    assert kept.start is not None
    assert kept.start["kept"] == "start"
    assert kept.start["window_error_trained"] > kept.start["window_error_start"]
    assert same.start is not None
    assert same.start["kept"] == "trained"
    # the start's one-step error and share, reported for the start
    assert [float(v) for v in figures[0][0]] == [float(v) for v in figures[1][0]]


def test_the_summary_says_when_the_linear_start_was_stored_instead_of_the_trained_model():
    """train's line for a model that is its start: both errors as recorded, and what to try; per
    member for an ensemble."""
    from phctl.workflows.training import start_kept_line

    record = {"horizon": 16, "window_error_start": 0.0422, "window_error_trained": 3.13, "kept": "start"}
    line = start_kept_line(record, ensemble=False, seed=0)
    assert line.startswith("stored the linear start, not the trained model")
    assert "16-step window error" in line
    assert "0.0422" in line
    assert "3.13" in line
    assert "--horizon" in line
    assert "\n" not in line
    assert start_kept_line(record, ensemble=True, seed=3).startswith("seed 3: stored the linear start")

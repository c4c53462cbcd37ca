"""Multi-step training (windows of K steps, curricula), each transition's own step, and
validation with early stopping and best-model selection."""

import json

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers.measurements import measured, oscillator
from helpers.training import WINDOWS_CONFIG, rough_windows, scripted, selection

from phctl.data import sample_windows, window_transitions
from phctl.errors import UsageError
from phctl.integrate import rk4_step
from phctl.io.hdf5 import read_trajectories
from phctl.training import (
    Checkpoints,
    Curriculum,
    Monitor,
    TrainOptions,
    Windows,
    fit,
    fit_ensemble,
    horizon_stages,
    init_model,
    make_windows,
    multi_step_loss,
    one_step_loss,
    window_error,
)


class Exact(eqx.Module):
    """The true oscillator as a model (vector_field only)."""

    def vector_field(self, x, u):
        return jnp.asarray(oscillator(0.0, x))


def test_windows_are_the_right_slices():
    rng = np.random.default_rng(0)
    states, controls = rng.normal(size=(3, 9, 2)).astype(np.float32), rng.normal(size=(3, 8, 1)).astype(np.float32)
    steps = rng.uniform(0.1, 0.2, (3, 8)).astype(np.float32)
    lengths = np.array([9, 5, 7])
    w = make_windows(states, controls, steps, lengths, 3)
    starts = np.asarray(w.starts)
    assert sorted(map(tuple, starts)) == [(i, t) for i, n in enumerate(lengths) for t in range(n - 3)]
    x0, u, xs, d = (np.asarray(a) for a in w.draw(jnp.arange(w.count)))
    for k, (i, t) in enumerate(starts):
        np.testing.assert_array_equal(x0[k], states[i, t])
        np.testing.assert_array_equal(u[k], controls[i, t : t + 3])
        np.testing.assert_array_equal(xs[k], states[i, t + 1 : t + 4])
        np.testing.assert_array_equal(d[k], steps[i, t : t + 3])
        assert t + 3 <= lengths[i] - 1  # never into the padding
    strided = make_windows(states, controls, steps, lengths, 2, stride=2)
    assert sorted(map(tuple, np.asarray(strided.starts))) == [
        (i, t) for i, n in enumerate(lengths) for t in range(0, n - 2, 2)
    ]
    with pytest.raises(UsageError, match="longer than the shortest"):
        make_windows(states, controls, steps, lengths, 5)


def test_horizon_one_is_the_one_step_loss(x64):
    model = init_model(WINDOWS_CONFIG, 0)
    rng = np.random.default_rng(1)
    x, xn = jnp.asarray(rng.normal(size=(16, 2))), jnp.asarray(rng.normal(size=(16, 2)))
    u = jnp.zeros((16, 0))
    one = one_step_loss(model, x, u, xn, 0.05)
    many = multi_step_loss(model, x, u[:, None], xn[:, None], jnp.full((16, 1), 0.05))
    assert float(one) == float(many)


def test_each_transition_is_integrated_with_its_own_step(x64, tmp_path):
    """On scipy data sampled at jittered times, the true system's K-step error is at the
    RK4 truncation level; integrating with the mean step instead is far off."""
    p = tmp_path / "m.h5"
    measured(p, jitter=0.3)
    data = read_trajectories(p)
    empty = np.zeros(data.states.shape[:2] + (0,))[:, :-1]
    own = make_windows(data.states, empty, data.step_sizes(), data.lengths, 8)
    mean = make_windows(data.states, empty, np.full_like(data.step_sizes(), data.dt), data.lengths, 8)
    assert float(window_error(Exact(), own)) < 1e-6
    assert float(window_error(Exact(), mean)) > 1e-3
    # and window_error at K = 1 is the mean one-step error over the valid transitions
    one = make_windows(data.states, empty, data.step_sizes(), data.lengths, 1)
    x, _, xn = data.transitions()
    dts = data.transition_steps()
    pred = np.stack([rk4_step(Exact().vector_field, jnp.asarray(xi), jnp.zeros(0), d) for xi, d in zip(x, dts)])
    assert float(window_error(Exact(), one)) == pytest.approx(np.mean(np.linalg.norm(pred - xn, axis=1)), rel=1e-12)


def test_curriculum_stages():
    assert horizon_stages(1, 32, 12_000) == [(0, 1), (2000, 2), (4000, 4), (6000, 8), (8000, 16), (10000, 32)]
    assert horizon_stages(1, 5, 4000) == [(0, 1), (1000, 2), (2000, 4), (3000, 5)]
    stages = horizon_stages(3, 20, 100)
    assert [k for _, k in stages] == [3, 6, 12, 20]
    assert [s for s, _ in stages] == [0, 25, 50, 75]
    assert horizon_stages(4, 4, 500) == [(0, 4)]


@pytest.mark.slow
def test_curriculum_resumes_bit_for_bit():
    opts = TrainOptions(steps=40, batch_size=8, seed=3, horizon=(1, 2))
    stages = horizon_stages(1, 2, opts.steps)
    assert stages == [(0, 1), (20, 2)]
    data = Curriculum(tuple((s, rough_windows(k)) for s, k in stages))
    whole = fit(init_model(WINDOWS_CONFIG, 3), data, 0.05, opts, monitor=Monitor(block_size=10))
    saved = []
    fit(
        init_model(WINDOWS_CONFIG, 3),
        data,
        0.05,
        opts,
        monitor=Monitor(block_size=10),
        checkpoints=Checkpoints(every=30, save=saved.append),
    )
    assert saved[0].step == 30  # inside the second stage
    resumed = fit(
        init_model(WINDOWS_CONFIG, 3),
        data,
        0.05,
        opts,
        monitor=Monitor(block_size=10),
        checkpoints=Checkpoints(resume=saved[0]),
    )
    for a, b in zip(jax.tree_util.tree_leaves(whole.model), jax.tree_util.tree_leaves(resumed.model)):
        np.testing.assert_array_equal(a, b)
    assert whole.history == resumed.history


def test_keep_best_returns_the_model_of_the_lowest_validation_error():
    opts = TrainOptions(steps=60, batch_size=8, keep="best")
    values = [9.0, 5.0, 2.0, 3.0, 4.0, 6.0, 7.0]  # the start, then every 10 steps
    validate, calls = scripted(values)
    result = fit(
        init_model(WINDOWS_CONFIG, 0), rough_windows(2), 0.05, opts, monitor=Monitor(validate=validate, eval_every=10)
    )
    assert len(calls) == 7
    assert selection(result)["best_step"] == 20
    assert selection(result)["best_error"] == 2.0
    assert selection(result)["final_error"] == 7.0
    assert selection(result)["stopped_at"] is None
    for a, b in zip(jax.tree_util.tree_leaves(result.model), jax.tree_util.tree_leaves(calls[2])):
        np.testing.assert_array_equal(a, b)
    assert [h.get("val_error") for h in result.history] == values[1:]  # the start is not logged
    last = fit(
        init_model(WINDOWS_CONFIG, 0),
        rough_windows(2),
        0.05,
        TrainOptions(steps=60, batch_size=8),
        monitor=Monitor(validate=scripted(values)[0], eval_every=10),
    )
    for a, b in zip(jax.tree_util.tree_leaves(last.model), jax.tree_util.tree_leaves(calls[-1])):
        np.testing.assert_array_equal(a, b)


def test_keep_best_keeps_the_start_when_training_only_makes_it_worse():
    start = init_model(WINDOWS_CONFIG, 0)
    validate, calls = scripted([1.0, 2.0, 3.0, 4.0])
    opts = TrainOptions(steps=30, batch_size=8, keep="best")
    result = fit(start, rough_windows(2), 0.05, opts, monitor=Monitor(validate=validate, eval_every=10))
    assert selection(result)["best_step"] == 0
    assert selection(result)["best_error"] == 1.0
    for a, b in zip(jax.tree_util.tree_leaves(result.model), jax.tree_util.tree_leaves(start)):
        np.testing.assert_array_equal(a, b)


def test_patience_stops_early():
    opts = TrainOptions(steps=60, batch_size=8, keep="best", patience=2)
    validate, calls = scripted([9.0, 5.0, 2.0, 3.0, 4.0, 1.0, 0.5])
    result = fit(
        init_model(WINDOWS_CONFIG, 0), rough_windows(2), 0.05, opts, monitor=Monitor(validate=validate, eval_every=10)
    )
    assert len(calls) == 5  # the start, then two validations without improvement after step 20
    assert selection(result)["stopped_at"] == 40
    assert result.history[-1]["step"] == 40


def test_ensemble_members_keep_their_own_best_and_equal_single_runs():
    opts = TrainOptions(steps=60, batch_size=8, keep="best")
    data = rough_windows(2)
    values = {0: [9.0, 3.0, 1.0, 2.0, 2.5, 2.6, 2.7], 1: [9.0, 3.0, 2.9, 2.8, 0.5, 0.6, 0.7]}  # the starts first
    made = {}

    def validate(model):  # the members' models arrive in seed order at each validation
        seed = len(made) % 2
        made[len(made)] = model
        return values[seed][(len(made) - 1) // 2]

    members = fit_ensemble(
        [init_model(WINDOWS_CONFIG, s) for s in (0, 1)],
        data,
        0.05,
        opts,
        [0, 1],
        monitor=Monitor(validate=validate, eval_every=10),
    )
    assert [selection(m)["best_step"] for m in members] == [20, 40]
    for seed, member in enumerate(members):
        single = fit(
            init_model(WINDOWS_CONFIG, seed),
            data,
            0.05,
            TrainOptions(steps=60, batch_size=8, keep="best", seed=seed),
            monitor=Monitor(validate=scripted(values[seed])[0], eval_every=10),
        )
        for a, b in zip(jax.tree_util.tree_leaves(member.model), jax.tree_util.tree_leaves(single.model)):
            np.testing.assert_array_equal(a, b)


@pytest.mark.slow
def test_train_through_the_cli_on_ragged_jittered_data(cli, tmp_path):
    train_file, test_file = tmp_path / "train.h5", tmp_path / "test.h5"
    measured(train_file, n_traj=12, seed=1)
    measured(test_file, n_traj=4, seed=2)
    store = ("--store", tmp_path / "store")
    common = ("--data", train_file, "--test", test_file, "--steps", "400", "--dissipation", "constant", *store, "-q")
    code, out, err = cli(
        "train",
        *common,
        "--horizon",
        "4",
        "--val-fraction",
        "0.25",
        "--keep",
        "best",
        "--eval-every",
        "100",
        "--name",
        "w",
    )
    assert code == 0, err
    assert "validation error" in err
    assert "--horizon without --val-fraction" not in err
    code, out, err = cli("store", "show", "w", *store)
    shown = json.loads(out)
    provenance = shown.get("provenance", shown)
    validation = provenance["validation"]
    assert validation["keep"] == "best"
    assert len(validation["held_out"]) == 3
    assert validation["horizon"] == 4
    assert provenance["training"]["horizon"] == [4, 4]
    assert provenance["sampling"] == "recorded times"
    losses = provenance["losses"]
    assert losses["test_one_step_error"] < losses["test_identity_one_step_error"]


@pytest.mark.parametrize(
    ("args", "code", "message"),
    [
        (("--horizon", "0"), 2, "--horizon"),
        (("--horizon", "8:2"), 2, "--horizon"),
        (("--horizon", "x"), 2, "--horizon"),
        (("--horizon", "80"), 2, "--horizon 80 is longer than the shortest"),
        (("--keep", "best"), 2, "--val-fraction"),
        (("--patience", "3"), 2, "--val-fraction"),
        (("--val-fraction", "1.5"), 2, "--val-fraction"),
        (("--val-fraction", "0.99"), 2, "would leave none"),
    ],
)
def test_bad_training_options_are_refused(cli, tmp_path, args, code, message):
    p = tmp_path / "m.h5"
    measured(p, n_traj=4, samples=80)  # the longest has 79 transitions
    store = tmp_path / "store"
    got, out, err = cli("train", "--data", p, "--steps", "10", "--store", store, "-q", *args)
    assert got == code, err
    assert message in err
    assert len(err.strip().splitlines()) == 1
    assert not store.exists() or not any((store / "objects").rglob("*"))


@pytest.mark.slow
def test_multi_step_without_validation_says_how_to_keep_the_best(cli, tmp_path):
    p = tmp_path / "m.h5"
    measured(p, n_traj=4, samples=80)
    code, out, err = cli("train", "--data", p, "--steps", "5", "--horizon", "4", "--store", tmp_path / "store", "-q")
    assert code == 0, err
    assert "--val-fraction 0.2 --keep best keeps the best by validation" in err


def test_sample_windows_stay_inside_each_trajectory():
    rng = np.random.default_rng(4)
    states, controls = rng.normal(size=(3, 12, 2)), rng.normal(size=(3, 11, 1))
    steps = rng.uniform(0.1, 0.2, (3, 11))
    lengths = np.array([12, 6, 9])
    x0, u, xs, dts = sample_windows(states, controls, steps, lengths, 10, 4, seed=0)
    for k in range(10):
        i, t = np.argwhere((states == x0[k][None, None]).all(-1))[0]
        assert t + 4 <= lengths[i] - 1
        np.testing.assert_array_equal(xs[k], states[i, t + 1 : t + 5])
        np.testing.assert_array_equal(u[k], controls[i, t : t + 4])
        np.testing.assert_array_equal(dts[k], steps[i, t : t + 4])
    x, uu, xn, dt = window_transitions(x0, u, xs, dts)
    np.testing.assert_array_equal(x[:4], np.concatenate([x0[:1], xs[0, :3]]))
    np.testing.assert_array_equal(xn[:4], xs[0])
    assert dt.shape == (40, 1)
    with pytest.raises(UsageError, match="windows of 4 steps"):
        sample_windows(states, controls, steps, lengths, 1000, 4, seed=0)


def _true_chain(noise, T=300):
    from phctl.simulation import simulate_system
    from phctl.systems import Composite, parse_subsystem

    parts = (parse_subsystem("spring-mass-damper:m=1,k=1.2,b=1.7"), parse_subsystem("duffing:m=1,k=1,a=0.5,b=0.3"))
    C = np.zeros((4, 4))
    C[1, 2], C[2, 1] = 1.0, -1.0
    rng = np.random.default_rng(0)
    truth = simulate_system(Composite(parts, C), rng.uniform(-1, 1, (5, 4)), np.zeros((5, T, 2)), 0.01)
    return parts, C, truth.states + rng.normal(scale=noise, size=truth.states.shape) if noise else truth.states


@pytest.mark.slow
def test_windows_recover_c_and_gains_exactly(x64):
    from phctl.coupling import estimate_coupling, fit_gains
    from phctl.systems import SparseCoupling

    parts, C, states = _true_chain(0.0, T=40)
    windows = sample_windows(states, np.zeros((5, 40, 2)), np.full((5, 40), 0.01), None, 4, 8, seed=1)
    x, u, xn, dt = window_transitions(*windows)
    fitted = estimate_coupling(parts, x, u, xn, dt, windows=windows)
    np.testing.assert_allclose(fitted, C, atol=1e-9)
    base = SparseCoupling.from_upper((4, 4), np.array([1]), np.array([2]), np.array([0.0]))
    (gain,) = fit_gains(parts, x, u, xn, dt, base, [(1, 2)], windows=windows)
    assert abs(gain - 1.0) < 1e-9


@pytest.mark.slow
def test_windows_fit_c_through_noise(x64):
    """With the true parts as submodels, only the measurement noise is left: the one-step fit
    drowns in it, the 64-step refinement from 4 windows (shooting nodes fitted too) does not."""
    from phctl.coupling import estimate_coupling, fit_gains
    from phctl.systems import SparseCoupling

    parts, C, noisy = _true_chain(0.01)
    steps = np.full((5, 300), 0.01)
    errors = {}
    for horizon in (1, 64):
        windows = sample_windows(noisy, np.zeros((5, 300, 2)), steps, None, 4, horizon, seed=1)
        x, u, xn, dt = window_transitions(*windows)
        fitted = estimate_coupling(parts, x, u, xn, dt, windows=windows)
        errors[horizon] = np.max(np.abs(fitted - C))
        assert np.array_equal(fitted, -fitted.T)
        base = SparseCoupling.from_upper((4, 4), np.array([1]), np.array([2]), np.array([0.0]))
        (gain,) = fit_gains(parts, x, u, xn, dt, base, [(1, 2)], windows=windows)
        assert abs(gain - 1.0) < 2 * errors[horizon] + 1e-2
    assert errors[64] < 2e-2 < errors[1]


@pytest.mark.slow  # a fresh process with two CPU devices
def test_windows_on_two_devices(on_two_cpu_devices):
    result = on_two_cpu_devices("windows_on_two_devices.py")
    assert result["devices"] == 2
    assert result["diff"] < 1e-5  # one model's windows split over devices: float32 rounding of the batch mean
    assert result["same"] == [True, True]  # members shared out over devices keep their single-run bits
    assert result["best"] == [20, 40]


def coupled_pair(t, x, g=0.6):
    """Two linear masses (m = 1, k = 1.2 and 0.8, b = 0.3 and 0.2), C[p1, p2] = g: by hand, for scipy."""
    q1, p1, q2, p2 = x
    return [p1, -1.2 * q1 - 0.3 * p1 + g * p2, p2, -0.8 * q2 - 0.2 * p2 - g * p1]


@pytest.mark.slow  # two fits of 500 Adam steps: 20-30 s on 2 cores
def test_a_state_dependent_term_learns_from_each_transitions_own_step():
    """On jittered, ragged scipy data of a known pair, C_phi(x) fitted over each transition's
    own step recovers the true gain; fitted over the mean step it cannot (the step sizes
    are not a function of the state)."""
    from scipy.integrate import solve_ivp

    from phctl.coupling import fit_state_coupling
    from phctl.systems import parse_subsystem

    rng = np.random.default_rng(5)
    x, xn, dts = [], [], []
    for _ in range(6):
        steps = 0.05 * (1 + 0.6 * rng.uniform(-1, 1, int(rng.integers(30, 60))))
        t = np.concatenate([[0.0], np.cumsum(steps)])
        sol = solve_ivp(coupled_pair, (0, t[-1]), rng.uniform(-1, 1, 4), t_eval=t, rtol=1e-11, atol=1e-12).y.T
        x.append(sol[:-1])
        xn.append(sol[1:])
        dts.append(steps)
    x, xn, dts = (np.concatenate(a).astype(np.float32) for a in (x, xn, dts))
    u = np.zeros((len(x), 2), np.float32)
    parts = [parse_subsystem(f"spring-mass-damper:m=1,k={k},b={b},law=linear") for k, b in ((1.2, 0.3), (0.8, 0.2))]
    options = TrainOptions(steps=500, learning_rate=2e-2, seed=0)
    windows = Windows.of(x, u[:, None], xn[:, None], dts[:, None])  # one transition each, its own step
    own = fit_state_coupling(parts, windows, options=options, width=8, depth=1)
    mean = fit_state_coupling(parts, (x, u, xn), float(dts.mean()), options=options, width=8, depth=1)
    gain = {name: np.asarray(jax.vmap(lambda s, m=m: m.coupling_at(s)[1, 3])(jnp.asarray(x))) for name, m in
            (("own", own), ("mean", mean))}  # fmt: skip
    assert np.median(np.abs(gain["own"] - 0.6)) < 0.01, np.median(gain["own"])
    assert np.median(np.abs(gain["mean"] - 0.6)) > 3 * np.median(np.abs(gain["own"] - 0.6))
    pred = jax.vmap(lambda a, b, d: rk4_step(own.vector_field, a, b, d))(
        jnp.asarray(x), jnp.asarray(u), jnp.asarray(dts)
    )
    err = np.linalg.norm(np.asarray(pred) - xn, axis=1).mean()
    assert err < 0.02 * np.linalg.norm(xn - x, axis=1).mean()  # under 2% of the identity predictor's


@pytest.mark.slow  # two fits of 400 Adam steps, one on 8-step windows (8 s; the default run is near 5 min)
def test_a_state_dependent_term_on_noisy_windows_beats_noisy_transitions():
    """Noise of std 0.01 on scipy states of a known pair: C_phi(x) trained on 8-step windows
    recovers the gain better than on single transitions, which the noise biases."""
    from scipy.integrate import solve_ivp

    from phctl.coupling import fit_state_coupling
    from phctl.systems import parse_subsystem

    rng = np.random.default_rng(6)
    t = np.arange(121) * 0.05
    clean = np.stack(
        [
            solve_ivp(coupled_pair, (0, t[-1]), rng.uniform(-1, 1, 4), t_eval=t, rtol=1e-11, atol=1e-12).y.T
            for _ in range(8)
        ]
    )
    states = (clean + rng.normal(scale=0.01, size=clean.shape)).astype(np.float32)
    controls = np.zeros((8, 120, 2), np.float32)
    steps = np.full((8, 120), 0.05, np.float32)
    parts = [parse_subsystem(f"spring-mass-damper:m=1,k={k},b={b},law=linear") for k, b in ((1.2, 0.3), (0.8, 0.2))]
    options = TrainOptions(steps=400, learning_rate=2e-2, seed=0)
    x, xn = states[:, :-1].reshape(-1, 4), states[:, 1:].reshape(-1, 4)
    single = fit_state_coupling(parts, (x, controls.reshape(-1, 2), xn), 0.05, options=options, width=8, depth=1)
    windowed = fit_state_coupling(
        parts, make_windows(states, controls, steps, None, 8), options=options, width=8, depth=1
    )
    at = jnp.asarray(clean[:, :-1].reshape(-1, 4), jnp.float32)
    error = {
        name: float(np.median(np.abs(np.asarray(jax.vmap(lambda s, m=m: m.coupling_at(s)[1, 3])(at)) - 0.6)))
        for name, m in (("single", single), ("windowed", windowed))
    }
    assert error["windowed"] < 0.5 * error["single"], error
    assert error["windowed"] < 0.02, error

"""Recordings with gaps (dropped samples): a rollout takes a long step in substeps, and no
training window spans one.

The data are scipy's, not phctl's: a stiff spring (k = 400, m = 1, so 20 rad/s) sampled at
100 Hz, with 18 samples dropped in the middle, as a camera tracker drops frames. One RK4 step
over the 0.19 s gap (omega h = 3.8) is outside RK4's stability interval (2.83), so a rollout that
takes it whole leaves the motion; with the gap split it follows the recording.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from phctl.integrate import GAP, max_step_of, rk4_rollout
from phctl.io.hdf5 import read_trajectories
from phctl.metrics import evaluate, rollout_program
from phctl.systems import parse_subsystem

K, B = 400.0, 0.5


def _recording(gap: tuple[int, int] = (100, 119), samples: int = 240) -> tuple[np.ndarray, np.ndarray]:
    """(times [T], states [T, 2]) of the damped spring from (0.3, 0), every 0.01 s, the samples
    strictly inside ``gap`` dropped."""
    t = np.arange(samples) * 0.01
    keep = (np.arange(samples) <= gap[0]) | (np.arange(samples) >= gap[1])
    t = t[keep]
    sol = solve_ivp(lambda _, x: [x[1], -K * x[0] - B * x[1]], (0, t[-1]), [0.3, 0.0], t_eval=t, rtol=1e-11, atol=1e-13)
    return t, sol.y.T


def test_the_step_bound_is_a_gaps_and_none_without_one():
    assert max_step_of(0.01) is None
    assert max_step_of(np.full((3, 50), 0.01)) is None
    jittered = 0.01 * (1 + 0.3 * np.random.default_rng(0).uniform(-1, 1, 200))
    assert max_step_of(jittered) is None  # jitter is not a gap: every step taken whole
    steps = np.concatenate([np.full(40, 0.01), [0.19], np.full(40, 0.01), np.zeros(7)])  # padding: zeros
    assert max_step_of(steps) == pytest.approx(GAP * 0.01, rel=1e-12)
    assert max_step_of(np.zeros(5)) is None


def test_substeps_are_rk4_at_the_shorter_step(x64):
    """A step of 6h under a bound of 1.5h is four RK4 steps of 1.5h with its input held: the
    same states as a rollout of the expanded steps, to rounding; steps within the bound are
    the bits of a rollout without one."""
    f = lambda x, u: jnp.array([x[1], -K * x[0] - B * x[1] + u[0]])  # noqa: E731
    h = 0.01
    x0 = jnp.array([0.3, -1.0])
    steps = np.array([h, h, 6 * h, h])
    u = np.array([[0.5], [-0.2], [1.0], [0.3]])
    split = rk4_rollout(f, x0, jnp.asarray(u), jnp.asarray(steps), max_step=1.5 * h)
    expanded = rk4_rollout(f, x0, jnp.asarray(u[[0, 1, 2, 2, 2, 2, 3]]), jnp.asarray([h, h, *[1.5 * h] * 4, h]))
    np.testing.assert_allclose(np.asarray(split), np.asarray(expanded)[[0, 1, 2, 6, 7]], rtol=0, atol=1e-13)
    whole = rk4_rollout(f, x0, jnp.asarray(u[[0, 1, 3]]), jnp.asarray([h, h, h]))
    bounded = rk4_rollout(f, x0, jnp.asarray(u[[0, 1, 3]]), jnp.asarray([h, h, h]), max_step=1.5 * h)
    assert np.array_equal(np.asarray(whole), np.asarray(bounded))


def test_a_rollout_across_a_gap_follows_the_recording(x64):
    """evaluate of the true spring on the recording with its gap: the rollout's error is RK4's
    own, within 1.5 times that of a rollout of the recording without the gap (0.0027 against
    0.0021, of an amplitude of 0.3), where the same program with the gap taken as one step is
    off by more than the amplitude itself."""
    true = parse_subsystem(f"spring-mass-damper:m=1,k={K},b={B},law=linear")
    errors, one_step = {}, {}
    for gap in ((100, 101), (100, 119)):  # none; 18 samples dropped
        t, x = _recording(gap)
        states, dt = x[None], np.diff(t)[None]
        controls = np.zeros((1, len(t) - 1, 1))
        metrics, predicted = evaluate(true, states, controls, dt)
        assert np.all(np.isfinite(list(metrics.values())))
        late = t >= 1.19  # the samples after the gap, in both
        errors[gap] = np.abs(np.asarray(predicted)[0, late] - x[late]).max()
        one_step[gap] = metrics["one_step_error"]
    assert errors[(100, 119)] < 1.5 * errors[(100, 101)], errors
    assert one_step[(100, 119)] < 1.5 * one_step[(100, 101)], one_step  # the gap's transition split too
    whole, _ = rollout_program(true, jnp.asarray(states), jnp.asarray(controls), jnp.asarray(dt), 1)
    assert np.abs(np.asarray(whole)[0, late] - x[late]).max() > 0.3  # the one step of 0.19 s


def test_an_ensemble_steps_across_a_gap_as_one_model_does(x64):
    """The members' program splits the gap as evaluate does: two members (the true spring twice)
    predict what evaluate predicts, whole or in chunks of one trajectory."""
    from phctl.ensemble import predict_members, stack_members, summarise_members

    true = parse_subsystem(f"spring-mass-damper:m=1,k={K},b={B},law=linear")
    t, x = _recording()
    states = np.stack([x, x * 0.5])
    dt = np.stack([np.diff(t)] * 2)
    controls = np.zeros((2, len(t) - 1, 1))
    _, alone = evaluate(true, states, controls, dt)
    ensemble = stack_members([true, true])
    predicted, _, _ = predict_members(ensemble, states, controls, dt)
    for member in predicted:
        np.testing.assert_allclose(member, np.asarray(alone), rtol=0, atol=1e-12)
    summary = summarise_members(ensemble, states, controls, dt, chunk=1)
    np.testing.assert_allclose(summary.mean, np.asarray(alone), rtol=0, atol=1e-12)


def test_no_training_window_spans_a_gap():
    """make_windows leaves out the windows that hold a step over the bound, and only those;
    steps without a gap keep every window, and where every window spans one all are kept."""
    from phctl.training import make_windows

    x, u = np.zeros((2, 11, 2)), np.zeros((2, 10, 0))
    steps = np.full((2, 10), 0.01)
    steps[0, 4] = 0.05  # trajectory 0's transition 4 (state 4 to 5)
    windows = make_windows(x, u, steps, None, 3)
    assert windows.max_step is None  # none spans a gap: window_error steps as the loss does
    starts = np.asarray(windows.starts).tolist()
    spanning = [[0, 2], [0, 3], [0, 4]]
    assert all(w not in starts for w in spanning)
    assert len(starts) == 2 * 8 - len(spanning)
    assert len(np.asarray(make_windows(x, u, np.full((2, 10), 0.01), None, 3).starts)) == 16
    everywhere = np.full((2, 10), 0.01)
    everywhere[:, 1::2] = 0.05  # half the steps long: the median is no longer the short one
    everywhere[:, 0::2] = 0.001
    kept = make_windows(x, u, everywhere, None, 3)
    assert len(np.asarray(kept.starts)) == 16
    assert kept.max_step is not None
    assert float(kept.max_step) == pytest.approx(GAP * np.median(everywhere), rel=1e-6)  # window_error splits them


def _gapped(path, trajectories: int = 6, samples: int = 300, seed: int = 0):
    """The spring (scipy), 100 Hz, three gaps of 5-19 dropped samples in each trajectory, noise
    of 1% on the position (0.3) and the momentum (6), with sample times and lengths (h5py)."""
    import h5py

    rng = np.random.default_rng(seed)
    times, states = np.full((trajectories, samples), np.nan), np.full((trajectories, samples, 2), np.nan)
    lengths = []
    for i in range(trajectories):
        t = np.arange(samples + 60) * 0.01
        keep = np.ones(len(t), bool)
        for g in rng.choice(np.arange(20, len(t) - 40), 3, replace=False):
            keep[g + 1 : g + 1 + rng.integers(5, 20)] = False
        t = t[keep][:samples]
        x0 = rng.uniform(-1, 1, 2) * [0.3, 6]
        sol = solve_ivp(lambda _, x: [x[1], -K * x[0] - B * x[1]], (0, t[-1]), x0, t_eval=t, rtol=1e-10, atol=1e-12)
        times[i, : len(t)], states[i, : len(t)] = t, sol.y.T + rng.normal(0, [0.003, 0.06], sol.y.T.shape)
        lengths.append(len(t))
    with h5py.File(path, "w") as f:
        f["states"], f["time"], f["lengths"] = states, times, np.asarray(lengths)


def test_training_on_a_recording_with_gaps_through_the_cli(cli, tmp_path):
    """`train --horizon 8` on the gapped spring, then `rollout`: the whole trajectories within 10% of
    the states' spread (0.034; 1.01 when the windows spanned the gaps, each gap one RK4 step)."""
    import json

    data, store = tmp_path / "gap.h5", tmp_path / "store"
    _gapped(data)
    assert max_step_of(read_trajectories(data).step_sizes()) == pytest.approx(0.015)
    code, _, err = cli(
        "train", "--data", data, "--steps", "300", "--horizon", "8", "--name", "g", "--store", store, "-q"
    )
    assert code == 0, err
    code, out, err = cli("rollout", "g", "--data", data, "--store", store, "--json")
    assert code == 0, err
    metrics = json.loads(out)
    assert metrics["rollout_share"] < 0.1, metrics

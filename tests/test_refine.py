"""One long recording: validation held out by time, and the full-batch L-BFGS stage after Adam
that it stops (on scipy data phctl did not write)."""

import json

import h5py
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from phctl.data import Trajectories
from phctl.workflows.training import split_validation


def duffing(t, x):
    q, p = x
    return [p, -q - 0.5 * q**3 - 0.1 * p]


def long_recording(path, samples=400, dt=0.05):
    t = np.arange(samples) * dt
    states = solve_ivp(duffing, (0, t[-1]), [1.2, 0.0], t_eval=t, rtol=1e-10, atol=1e-12).y.T
    with h5py.File(path, "w") as f:
        f["states"] = states[None]
        f.attrs["dt"] = dt
    return states


def test_one_recording_is_split_by_time():
    states = np.random.default_rng(0).normal(size=(1, 101, 2))
    controls = np.random.default_rng(1).normal(size=(1, 100, 1))
    train, val, held = split_validation(Trajectories(states, controls, 0.1), 0.2, "x.h5")
    assert held == ("after_state", 80)
    assert val is not None
    np.testing.assert_array_equal(train.states, states[:, :81])  # transitions 0..79
    np.testing.assert_array_equal(val.states, states[:, 80:])  # transitions 80..99
    np.testing.assert_array_equal(train.controls, controls[:, :80])
    np.testing.assert_array_equal(val.controls, controls[:, 80:])
    assert train.num_steps + val.num_steps == 100


@pytest.mark.parametrize("fraction", [0.6, 0.001])
def test_a_split_by_time_that_leaves_too_little_is_refused(fraction):
    from phctl.errors import UsageError

    with pytest.raises(UsageError, match="val_fraction"):
        split_validation(Trajectories(np.zeros((1, 101, 2)), None, 0.1), fraction, "x.h5")


@pytest.mark.slow  # 15-35 s: an opt-in stage; benchmarks/measured.py's refine variant runs it end to end
def test_refine_lowers_the_long_validation_error_and_is_recorded(cli, tmp_path):
    long_recording(tmp_path / "d.h5")
    store = tmp_path / "store"
    args = ("train", "--data", tmp_path / "d.h5", "--steps", "300", "--val-fraction", "0.25", "--x64")
    code, out, err = cli(*args, "--refine", "100", "--store", store, "-q")
    assert code == 0, err
    provenance = json.loads(cli("store", "show", out.split()[-1], "--store", store)[1])["provenance"]
    refinement = provenance["refinement"]
    assert refinement["method"] == "lbfgs"
    assert refinement["val_horizon"] == 64
    assert 0 < refinement["iterations"] <= 100
    assert refinement["best_iteration"] > 0
    # Adam stopped after 300 steps, far from the minimum: the full-batch stage gets much closer.
    assert refinement["val_error_after"] < 0.5 * refinement["val_error_before"], refinement
    assert provenance["validation"]["held_out"] == ["after_state", 299]  # 399 transitions, 100 held out


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (("--refine", "10"), "--val-fraction"),
        (("--refine", "10", "--val-fraction", "0.2", "--seeds", "0-1"), "--seeds"),
        (("--refine", "-1"), "--refine"),
    ],
)
def test_bad_refine_options_are_refused_and_write_nothing(cli, tmp_path, args, message):
    long_recording(tmp_path / "d.h5", samples=50)
    store = tmp_path / "store"
    code, out, err = cli("train", "--data", tmp_path / "d.h5", "--steps", "5", "--store", store, *args)
    assert code == 2, err
    assert message in err
    assert len(err.strip().splitlines()) == 1
    assert not store.exists() or not any((store / "objects").rglob("*"))

"""Measured data: HDF5 schema version 2 (sample times, ragged trajectories), written here
with h5py and scipy, not by phctl."""

import h5py
import numpy as np
import pytest
from helpers import cli_power_rounding, h5
from helpers.measurements import measured

from phctl.data import Trajectories
from phctl.errors import InvalidInputError
from phctl.io.hdf5 import read_trajectories, write_trajectories


def test_version_2_reads_times_and_lengths(tmp_path):
    p = tmp_path / "m.h5"
    time, states, lengths = measured(p)
    data = read_trajectories(p)
    np.testing.assert_array_equal(data.lengths, lengths)
    assert not data.uniform
    assert data.ragged
    for i, n in enumerate(lengths):
        np.testing.assert_array_equal(data.states[i, :n], states[i, :n])
        np.testing.assert_array_equal(data.step_sizes()[i, : n - 1], np.diff(time[i, :n]))
        assert np.all(data.step_sizes()[i, n - 1 :] == 0)  # padding: no step
        assert np.all(data.states[i, n:] == states[i, n - 1])  # padding held at the last state
    assert np.all(np.isfinite(data.states))
    x, u, xn = data.transitions()
    assert len(x) == int((lengths - 1).sum()) == len(data.transition_steps())
    np.testing.assert_array_equal(
        data.transition_steps(), np.concatenate([np.diff(time[i, :n]) for i, n in enumerate(lengths)])
    )
    # dt was left out: it is the mean step
    assert data.dt == pytest.approx(np.mean(data.transition_steps()))


def test_round_trip_writes_version_2_only_when_needed(tmp_path):
    p, q = tmp_path / "m.h5", tmp_path / "again.h5"
    measured(p, with_dt=True)
    data = read_trajectories(p)
    write_trajectories(q, data)
    again = read_trajectories(q)
    with h5py.File(q) as f:
        assert f.attrs["schema_version"] == 2
        assert data.lengths is not None
        n = data.lengths[1]
        assert np.isnan(h5.array(f, "states")[1, n:]).all()  # padding is written as NaN
        assert np.isnan(h5.array(f, "time")[1, n:]).all()
    for name in ("states", "time", "lengths"):
        np.testing.assert_array_equal(getattr(again, name), getattr(data, name))
    assert again.content_hash() == data.content_hash()
    uniform = Trajectories(states=np.zeros((2, 5, 2)), controls=None, dt=0.1)
    write_trajectories(q, uniform)
    with h5py.File(q) as f:
        assert f.attrs["schema_version"] == 1
        assert "time" not in f
        assert "lengths" not in f


def test_content_hash_sees_times(tmp_path):
    p = tmp_path / "m.h5"
    measured(p, ragged=False)
    data = read_trajectories(p)
    assert data.time is not None
    shifted = Trajectories(data.states, None, data.dt, time=data.time * 1.01)
    assert shifted.content_hash() != data.content_hash()
    plain = Trajectories(data.states, None, data.dt)
    assert plain.content_hash() != data.content_hash()


def _edit(path, **change):
    with h5py.File(path, "a") as f:
        for name, value in change.items():
            del f[name]
            f.create_dataset(name, data=value)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ("nan_inside", "outside the padding"),
        ("long", "at most"),
        ("short", "at least 2"),
        ("backwards", "does not increase"),
        ("repeated", "does not increase"),
        ("no_dt", "'dt'"),
        ("fractional", "whole numbers"),
    ],
)
def test_bad_measurements_are_refused(tmp_path, change, message):
    p = tmp_path / "m.h5"
    time, states, lengths = measured(p)
    if change == "nan_inside":
        states[2, 3, 0] = np.nan
        _edit(p, states=states)
    elif change == "long":
        _edit(p, lengths=np.where(np.arange(len(lengths)) == 1, states.shape[1] + 1, lengths))
    elif change == "short":
        _edit(p, lengths=np.where(np.arange(len(lengths)) == 1, 1, lengths))
    elif change == "backwards":
        time[1, 4] = time[1, 2]
        _edit(p, time=time)
    elif change == "repeated":
        time[1, 4] = time[1, 3]
        _edit(p, time=time)
    elif change == "no_dt":
        with h5py.File(p, "a") as f:
            del f["time"]
    elif change == "fractional":
        _edit(p, lengths=lengths + 0.5)
    with pytest.raises(InvalidInputError, match=message) as e:
        read_trajectories(p)
    assert "\n" not in str(e.value)


def test_cli_refuses_bad_measurements_in_one_line_and_writes_nothing(cli, tmp_path):
    p = tmp_path / "m.h5"
    time, states, lengths = measured(p)
    time[0, 10] = time[0, 9]
    _edit(p, time=time)
    store = tmp_path / "store"
    code, out, err = cli("train", "--data", p, "--steps", "10", "--store", store, "-q")
    assert code == 3
    assert len(err.strip().splitlines()) == 1
    assert "does not increase" in err
    assert not store.exists() or not any((store / "objects").rglob("*"))


def write_csv(path, rows, header=("id", "t", "q", "p", "u")):
    import csv

    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(header)
        w.writerows(rows)


def test_import_csv_round_trip(cli, tmp_path):
    """Interleaved rows of three trajectories of different lengths, uneven times."""
    rng = np.random.default_rng(3)
    truth = {}
    for name, n in (("a", 7), ("b", 4), ("c", 6)):
        t = np.cumsum(np.concatenate([[0.5], rng.uniform(0.05, 0.15, n - 1)]))
        truth[name] = (t, rng.normal(size=(n, 2)), rng.normal(size=n))
    rows = [(name, t[k], *x[k], u[k]) for name, (t, x, u) in truth.items() for k in range(len(t))]
    order = np.argsort([r[1] for r in rows], kind="stable")  # by time: trajectories interleave
    write_csv(tmp_path / "m.csv", [rows[i] for i in order])
    out = tmp_path / "m.h5"
    code, _, err = cli(
        "import-csv", tmp_path / "m.csv", out, "--time", "t", "--states", "q,p", "--controls", "u", "--trajectory", "id"
    )
    assert code == 0, err
    data = read_trajectories(out)
    assert data.time is not None
    assert data.controls is not None
    assert data.meta["coordinates"] == ["q", "p"]
    assert data.meta["schema_version"] == 2
    first_seen = [rows[i][0] for i in order]
    names = list(dict.fromkeys(first_seen))
    for i, name in enumerate(names):
        t, x, u = truth[name]
        n = len(t)
        assert data.valid_lengths()[i] == n
        np.testing.assert_array_equal(data.time[i, :n], t)
        np.testing.assert_array_equal(data.states[i, :n], x)
        np.testing.assert_array_equal(data.controls[i, : n - 1, 0], u[:-1])  # the last sample's input acts on nothing
        np.testing.assert_allclose(data.step_sizes()[i, : n - 1], np.diff(t))


@pytest.mark.parametrize(
    ("rows", "args", "message"),
    [
        ([], (), "no samples"),
        ([("a", 0, 1, 2, 0), ("a", 0.1, "x", 2, 0)], (), "line 3: column 'q' holds 'x', not a number"),
        ([("a", 0, 1, 2, 0), ("a", 0.1, "nan", 2, 0)], (), "values must be finite"),
        (
            [("a", 0, 1, 2, 0), ("a", 0.2, 1, 2, 0), ("a", 0.1, 1, 2, 0)],
            (),
            "line 4: the time of trajectory 'a' goes back",
        ),
        ([("a", 0, 1, 2, 0), ("a", 0, 1, 2, 0)], (), "repeats"),
        ([("a", 0, 1, 2, 0), ("a", 0.1, 1, 2, 0), ("b", 0, 1, 2, 0)], (), "trajectory 'b' has 1 sample"),
        ([("a", 0, 1, 2, 0), ("a", 0.1, 1, 2)], (), "line 3: 4 cells"),
        ([("a", 0, 1, 2, 0)], ("--controls", "v"), "no column 'v'"),
    ],
)
def test_import_csv_refuses_bad_files(cli, tmp_path, rows, args, message):
    write_csv(tmp_path / "m.csv", rows)
    out = tmp_path / "m.h5"
    code, _, err = cli(
        "import-csv", tmp_path / "m.csv", out, "--time", "t", "--states", "q,p", "--trajectory", "id", *args
    )
    assert code == 3, err
    assert message in err
    assert len(err.strip().splitlines()) == 1
    assert not out.exists()


def test_import_csv_refuses_an_empty_file(cli, tmp_path):
    (tmp_path / "m.csv").write_text("")
    code, _, err = cli("import-csv", tmp_path / "m.csv", tmp_path / "m.h5", "--time", "t", "--states", "q")
    assert code == 3
    assert "empty" in err
    assert not (tmp_path / "m.h5").exists()


@pytest.mark.slow
def test_metrics_use_each_step_and_leave_out_the_padding(x64, tmp_path):
    """evaluate on ragged, jittered data equals evaluating each trajectory's samples alone,
    combined by their counts; with the mean step instead of each one, the true system is off."""
    import jax.numpy as jnp

    from phctl.metrics import evaluate
    from phctl.systems import parse_subsystem

    p = tmp_path / "m.h5"
    measured(p, jitter=0.3)  # k=1.3, b=0.2: a linear spring-mass-damper of m=1
    data = read_trajectories(p)
    assert data.lengths is not None
    true = parse_subsystem("spring-mass-damper:m=1,k=1.3,b=0.2,law=linear")
    u = np.zeros(data.states.shape[:2] + (1,))[:, :-1]
    metrics, predicted = evaluate(true, data.states, u, data.step_sizes(), mask=data.transition_mask())
    assert metrics["one_step_error"] < 1e-7
    assert metrics["rollout_error"] < 1e-6
    assert metrics["max_power_violation"] <= cli_power_rounding(metrics, 3, np.float64)  # -b p^2 <= 0, rounded
    off, _ = evaluate(true, data.states, u, np.full_like(data.step_sizes(), data.dt), mask=data.transition_mask())
    assert off["one_step_error"] > 100 * metrics["one_step_error"]
    sums = {k: 0.0 for k in ("one_step_error", "identity_one_step_error", "rollout_error", "mean_state_norm")}
    for i, n in enumerate(data.lengths):
        alone, pred = evaluate(
            true, data.states[i : i + 1, :n], u[i : i + 1, : n - 1], data.step_sizes()[i : i + 1, : n - 1]
        )
        np.testing.assert_allclose(np.asarray(predicted)[i, :n], np.asarray(pred)[0], rtol=0, atol=1e-14)
        for k in sums:
            sums[k] += alone[k] * (n - 1)
    for k, total in sums.items():
        assert metrics[k] == pytest.approx(total / int((data.lengths - 1).sum()), rel=1e-12), k
    assert jnp.all(jnp.isfinite(predicted))


def test_rollout_of_measured_data_through_the_cli(cli, small_data, tmp_path):
    p, out, fig = tmp_path / "m.h5", tmp_path / "pred.h5", tmp_path / "m.png"
    measured(p, jitter=0.3)
    store = ("--store", small_data["store"])
    code, stdout, err = cli(
        "rollout", "m1", "--data", p, "--out", out, "--json", "--plot", fig, "--plot-trajectory", "1", *store
    )
    assert code == 0, err
    assert fig.stat().st_size > 1000
    metrics = __import__("json").loads(stdout)
    assert all(np.isfinite(v) for v in metrics.values() if isinstance(v, float))
    data, pred = read_trajectories(p), read_trajectories(out)
    assert data.lengths is not None
    np.testing.assert_array_equal(pred.lengths, data.lengths)
    np.testing.assert_array_equal(pred.time, data.time)
    with h5py.File(out) as f:
        assert f.attrs["schema_version"] == 2
        assert np.isnan(h5.array(f, "states")[1, data.lengths[1] :]).all()

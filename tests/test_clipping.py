"""Clipped (saturated) samples: the 'mask' dataset, import-csv --clip-above/--clip-below, the loss
and the rollout metrics that leave masked samples out, and the warning for files without a mask
(issue 38, item 3). The data are integrated by scipy and written as CSV or with h5py, not by phctl."""

import json
import os
import shutil

import equinox as eqx
import h5py
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import h5
from scipy.integrate import solve_ivp

from phctl.data import Trajectories, plateaus
from phctl.errors import InvalidInputError
from phctl.io.hdf5 import read_trajectories, write_trajectories
from phctl.training import make_windows, multi_step_loss, window_error

DT = 0.1
CLIP = 0.5  # the position sensor saturates here


def oscillator(x0, amp: float, w: float, steps: int) -> tuple[np.ndarray, np.ndarray]:
    """A damped oscillator (q' = p, p' = -q - 0.3 p + u) under u = amp sin(w t), held over each
    step, by scipy's DOP853: states [steps + 1, 2], inputs [steps]."""
    u = amp * np.sin(w * DT * np.arange(steps))
    xs = [np.asarray(x0, float)]
    for k in range(steps):
        sol = solve_ivp(
            lambda t, x, uk=u[k]: [x[1], -x[0] - 0.3 * x[1] + uk], (0, DT), xs[-1], method="DOP853", rtol=1e-10
        )
        xs.append(sol.y[:, -1])
    return np.array(xs), u


def recordings(count: int, steps: int, seed: int = 0) -> list[tuple[np.ndarray, np.ndarray]]:
    rng = np.random.default_rng(seed)
    return [
        oscillator(rng.uniform(-1, 1, 2), rng.uniform(0.5, 1.0), rng.uniform(0.6, 1.4), steps) for _ in range(count)
    ]


def write_csv(path, records, clip_q: float | None = CLIP) -> None:
    """Long-format CSV, the position as a sensor that saturates at ``clip_q`` records it."""
    lines = ["id,t,q,p,u"]
    for i, (xs, u) in enumerate(records):
        q = xs[:, 0] if clip_q is None else np.minimum(xs[:, 0], clip_q)
        for k in range(len(xs)):
            uk = float(u[k]) if k < len(u) else 0.0
            lines.append(f"{i},{k * DT!r},{float(q[k])!r},{float(xs[k, 1])!r},{uk!r}")
    path.write_text("\n".join(lines) + "\n")


def import_args(csv, out, *flags):
    return ("import-csv", csv, out, "--time", "t", "--states", "q,p", "--controls", "u", "--trajectory", "id", *flags)


def test_import_marks_clipped_samples_and_the_mask_round_trips(cli, tmp_path):
    records = recordings(3, 60)
    # Trajectories of different lengths: the padding is never masked.
    records[1] = (records[1][0][:41], records[1][1][:40])
    csv, out = tmp_path / "m.csv", tmp_path / "m.h5"
    write_csv(csv, records)
    code, _, err = cli(*import_args(csv, out, "--clip-above", f"q={CLIP}", "--clip-below", "p=-0.4"))
    assert code == 0, err
    expected = np.zeros((3, 61, 2), bool)
    for i, (xs, _) in enumerate(records):
        expected[i, : len(xs), 0] = np.minimum(xs[:, 0], CLIP) >= CLIP
        expected[i, : len(xs), 1] = xs[:, 1] <= -0.4
    assert expected[..., 0].sum() > 10
    assert expected[..., 1].sum() > 10
    assert f"masked {int(expected.sum())} clipped sample(s) (q {int(expected[..., 0].sum())}" in err
    with h5py.File(out) as f:
        assert f.attrs["schema_version"] == 3
        assert h5.dataset(f, "mask").dtype == bool
        np.testing.assert_array_equal(h5.array(f, "mask"), expected)
    data = read_trajectories(out)
    assert data.mask is not None
    np.testing.assert_array_equal(data.mask, expected)
    again = tmp_path / "again.h5"
    write_trajectories(again, data)
    back = read_trajectories(again)
    assert back.mask is not None
    np.testing.assert_array_equal(back.mask, expected)
    assert back.content_hash() == data.content_hash()
    # The hash sees the mask: the same states without it are other data.
    code, _, err = cli(*import_args(csv, tmp_path / "plain.h5"))
    assert code == 0, err
    plain = read_trajectories(tmp_path / "plain.h5")
    assert plain.mask is None
    assert plain.content_hash() != data.content_hash()
    np.testing.assert_array_equal(plain.states, data.states)
    # One value clips every state column.
    code, _, err = cli(*import_args(csv, tmp_path / "both.h5", "--clip-above", str(CLIP)))
    assert code == 0, err
    both = read_trajectories(tmp_path / "both.h5")
    assert both.mask is not None
    np.testing.assert_array_equal(
        both.mask, (plain.states >= CLIP) & (np.arange(61) < plain.valid_lengths()[:, None])[..., None]
    )


def test_a_mask_that_masks_nothing_is_none(cli, tmp_path):
    csv, out = tmp_path / "m.csv", tmp_path / "m.h5"
    write_csv(csv, recordings(2, 30), clip_q=None)
    code, _, err = cli(*import_args(csv, out, "--clip-above", "q=100"))
    assert code == 0, err
    assert "nothing is masked" in err
    with h5py.File(out) as f:
        assert "mask" not in f
        assert f.attrs["schema_version"] == 2
    # A hand-written mask of zeros reads as no mask: such a file trains as one without.
    with h5py.File(out, "a") as f:
        f["mask"] = np.zeros(h5.dataset(f, "states").shape, np.uint8)
    assert read_trajectories(out).mask is None


@pytest.mark.parametrize(
    "flags",
    [
        ("--clip-above", "ten"),
        ("--clip-above", "q=abc"),
        ("--clip-below", "q=nan"),
        ("--clip-above", "q=inf"),
        ("--clip-above", "u=1"),  # a control, not a state column
        ("--clip-above", "x=1"),
        ("--clip-above", "q=1,q=2"),
        ("--clip-below", "=1"),
    ],
)
def test_bad_clip_values_are_usage_errors(cli, tmp_path, flags):
    csv, out = tmp_path / "m.csv", tmp_path / "m.h5"
    write_csv(csv, recordings(1, 10))
    code, _, err = cli(*import_args(csv, out, *flags))
    assert code == 2, err
    assert len(err.strip().splitlines()) == 1
    assert flags[0] in err
    assert not out.exists()
    assert sorted(os.listdir(tmp_path)) == ["m.csv"]


BAD_MASKS = {
    "float": np.zeros((8, 61, 2)),
    "shape": np.zeros((8, 61, 3), bool),
    "rank": np.zeros((8, 61), bool),
    "values": np.full((8, 61, 2), 2, np.uint8),
    "strings": np.full((8, 61, 2), b"x"),
}


@pytest.mark.parametrize("case", sorted(BAD_MASKS))
def test_bad_mask_datasets_are_refused(cli, small_data, tmp_path, case):
    p = tmp_path / "bad.h5"
    shutil.copy(small_data["dir"] / "s1.h5", p)  # 8 trajectories of 61 states of 2
    with h5py.File(p, "a") as f:
        f["mask"] = BAD_MASKS[case]
    with pytest.raises(InvalidInputError, match="mask"):
        read_trajectories(p)
    store = small_data["store"]
    before = sorted(os.listdir(tmp_path)), sorted(os.listdir(store))
    for args in (
        ["rollout", "m1", "--data", p, "--out", tmp_path / "pred.h5", "--store", store],
        ["train", "--data", p, "--steps", "10", "--store", store, "-q"],
    ):
        code, _, err = cli(*args)
        assert code == 3, err
        assert len(err.strip().splitlines()) == 1
        assert "'mask'" in err
        assert "Traceback" not in err
    assert (sorted(os.listdir(tmp_path)), sorted(os.listdir(store))) == before


def test_masked_values_do_not_reach_the_loss(x64):
    """The loss and the validation error of windows over masked samples do not depend on the
    masked values at all (the same bits, gradient included), no window starts at a masked state,
    and with nothing masked the weighted loss is the plain one."""
    xs, u = oscillator([0.8, 0.0], 0.7, 1.0, 40)
    states, controls, steps = xs[None], u[None, :, None], np.full((1, 40), DT)
    mask = np.zeros(states.shape, bool)
    mask[0, 10:15, 0] = True  # five clipped positions
    mask[0, 30, :] = True  # one sample lost whole
    garbage = np.where(mask, 123.0, states)
    model = Linear(jnp.asarray([[0.1, 0.9], [-1.2, -0.2]]), jnp.asarray([0.3, 1.1]))

    def loss_and_grad(s, K, mask=mask):
        w = make_windows(s, controls, steps, None, K, mask=mask)
        value, grad = eqx_value_and_grad(model, w)
        return w, value, grad, window_error(model, w)

    hit = mask[0].any(-1)
    for K in (1, 4):
        starts = np.asarray(make_windows(states, controls, steps, None, K, mask=mask).starts)
        assert not hit[starts[:, 1]].any()
        assert len(starts) == (41 - K) - int(hit[: 41 - K].sum())
    _, value, grad, error = loss_and_grad(states, 4)
    _, value2, grad2, error2 = loss_and_grad(garbage, 4)
    assert float(value) == float(value2)
    assert float(error) == float(error2)
    for a, b in zip(jax.tree_util.tree_leaves(grad), jax.tree_util.tree_leaves(grad2)):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    # With nothing masked (weights all 1) the loss and the error are the plain ones.
    ones = make_windows(states, controls, steps, None, 4, mask=np.zeros_like(mask))
    plain = make_windows(states, controls, steps, None, 4)
    assert ones.weights is not None
    assert plain.weights is None
    np.testing.assert_allclose(float(whole_loss(model, ones)), float(whole_loss(model, plain)), rtol=1e-13)
    np.testing.assert_allclose(float(window_error(model, ones)), float(window_error(model, plain)), rtol=1e-13)
    # "drop": only windows holding no masked sample, and no weights.
    dropped = make_windows(states, controls, steps, None, 4, mask=mask, masked="drop")
    assert dropped.weights is None
    for t in np.asarray(dropped.starts)[:, 1]:
        assert not mask[0, t : t + 5].any()


class Linear(eqx.Module):
    """A linear vector field A x + b u: the loss's masking, without a network to compile."""

    A: jax.Array
    b: jax.Array

    def vector_field(self, x, u):
        return self.A @ x + self.b * u[0]


@eqx.filter_jit
def eqx_value_and_grad(model, windows):
    batch = windows.draw(jnp.arange(windows.count))
    return eqx.filter_value_and_grad(lambda m: multi_step_loss(m, *batch))(model)


@eqx.filter_jit
def whole_loss(model, windows):
    return multi_step_loss(model, *windows.draw(jnp.arange(windows.count)))


def test_rollout_metrics_leave_masked_samples_out(cli, small_data, tmp_path):
    store, source = small_data["store"], small_data["dir"] / "s1.h5"
    masked = tmp_path / "masked.h5"
    shutil.copy(source, masked)
    states = read_trajectories(source).states
    mask = np.zeros(states.shape, np.uint8)  # integers 0 and 1 as well as bool
    mask[:, 20:30, 0] = 1
    mask[2, 0, 1] = 1  # a rollout that starts at a masked sample
    with h5py.File(masked, "a") as f:
        f["mask"] = mask
    runs = {}
    for name, data in (("plain", source), ("masked", masked)):
        code, out, err = cli(
            "rollout", "m1", "--data", data, "--out", tmp_path / f"{name}-pred.h5", "--json", "--store", store
        )
        assert code == 0, err
        runs[name] = json.loads(out.strip().splitlines()[-1]), err
        with h5py.File(tmp_path / f"{name}-pred.h5") as f:
            runs[name] += (h5.array(f, "states"),)
    (plain, _plain_err, predicted), (metrics, err, predicted_masked) = runs["plain"], runs["masked"]
    assert "masked_samples" not in plain
    hit = np.any(np.asarray(mask, bool), axis=-1)
    clean = ~hit[:, :-1] & ~hit[:, 1:]
    assert metrics["masked_samples"] == int(hit.sum()) == 8 * 10 + 1
    assert metrics["masked_values"] == int(mask.sum())
    assert metrics["scored_transitions"] == int(clean.sum())
    assert "start at a masked sample" in err
    assert "trajectory 2 " in err
    # The rollout runs through the masked samples as through any: the same prediction.
    np.testing.assert_array_equal(predicted_masked, predicted)
    errors = np.linalg.norm(predicted[:, 1:] - states[:, 1:], axis=-1)
    np.testing.assert_allclose(metrics["rollout_error"], errors[clean].mean(), rtol=1e-5)
    np.testing.assert_allclose(plain["rollout_error"], errors.mean(), rtol=1e-5)
    assert metrics["rollout_error"] != pytest.approx(plain["rollout_error"], rel=1e-3)
    identity = np.linalg.norm(states[:, 1:] - states[:, :-1], axis=-1)
    np.testing.assert_allclose(metrics["identity_one_step_error"], identity[clean].mean(), rtol=1e-5)


def test_plateaus_find_a_clipped_coordinate_and_only_that():
    records = recordings(4, 120)
    states = np.stack([xs for xs, _ in records])
    clipped = states.copy()
    clipped[..., 0] = np.minimum(clipped[..., 0], CLIP)
    found = plateaus(Trajectories(clipped, None, DT))
    runs = [
        np.diff(np.flatnonzero(np.diff(np.concatenate([[0], row == CLIP, [0]]).astype(int)))) for row in clipped[..., 0]
    ]
    assert [(p.coordinate, p.side, p.value) for p in found] == [(0, "above", CLIP)]
    assert found[0].samples == max(int(r[::2].max()) if r.size else 0 for r in runs) >= 10
    assert plateaus(Trajectories(states, None, DT)) == []  # a free oscillator peaks, it does not sit
    assert plateaus(Trajectories(np.zeros((2, 30, 2)), None, DT)) == []  # constant: nothing drives it
    masked = Trajectories(clipped, None, DT, mask=clipped == CLIP)
    assert plateaus(masked)  # found, but train does not warn where the file has a mask (below)


def test_commands_that_fit_on_every_sample_refuse_a_mask(cli, small_data, tmp_path):
    p = tmp_path / "c.h5"
    shutil.copy(small_data["dir"] / "c.h5", p)
    with h5py.File(p, "a") as f:
        f["mask"] = np.ones(h5.dataset(f, "states").shape, bool)
    store = small_data["store"]
    code, _, err = cli("fit-coupling", "m1", "m2", "--data", p, "--out", tmp_path / "C.npy", "--store", store)
    assert code == 3, err
    assert len(err.strip().splitlines()) == 1
    assert "does not leave out" in err
    assert not (tmp_path / "C.npy").exists()


@pytest.mark.slow
def test_training_with_the_mask_rolls_out_better(cli, tmp_path):
    """The position sensor saturates at 0.5 over long stretches of the training recordings. Trained
    on the clipped samples, the model learns a position that stops while its momentum runs on;
    with the clipped samples masked it learns the oscillator. Judged on the rollout of an
    unclipped validation record driven by another input."""
    csv = tmp_path / "train.csv"
    records = recordings(6, 120)
    write_csv(csv, records)
    share = np.mean([np.mean(xs[:, 0] >= CLIP) for xs, _ in records])
    assert share > 0.15  # long clipped stretches
    xs, u = oscillator([0.3, -0.2], 0.8, 1.1, 200)
    val = tmp_path / "val.h5"
    with h5py.File(val, "w") as f:
        f["states"], f["controls"], f.attrs["dt"] = xs[None], u[None, :, None], DT
    store = tmp_path / "store"
    errors, warnings = {}, {}
    for name, flags in (("plain", ()), ("masked", ("--clip-above", f"q={CLIP}"))):
        data = tmp_path / f"{name}.h5"
        code, _, err = cli(*import_args(csv, data, *flags))
        assert code == 0, err
        code, _, err = cli("train", "--data", data, "--steps", "60", "--store", store, "--name", name, "-q")
        assert code == 0, err
        warnings[name] = err
        code, out, err = cli("rollout", name, "--data", val, "--json", "--store", store)
        assert code == 0, err
        errors[name] = json.loads(out.strip().splitlines()[-1])["rollout_error"]
    assert f"coordinate q sits at its maximum {CLIP:g}" in warnings["plain"]
    assert f"--clip-above q={CLIP:g}" in warnings["plain"]
    assert "sits at its" not in warnings["masked"]
    scale = float(np.mean(np.linalg.norm(xs[1:], axis=-1)))
    assert errors["masked"] < 0.05 * scale < errors["plain"]
    assert errors["masked"] < 0.1 * errors["plain"]
    code, out, _ = cli("store", "show", "masked", "--store", store)
    assert code == 0
    assert "masked_samples" in out

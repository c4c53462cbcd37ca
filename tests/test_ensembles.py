"""Ensembles: stacking and one-program prediction (exact against single models), the band and its
calibration (on synthetic draws with known coverage), ensembles as store objects, composing and
rolling them out through the CLI on parts that scipy simulated, and the refusals."""

from __future__ import annotations

import json

import h5py
import jax
import numpy as np
import pytest
from helpers.h5 import array
from helpers.models import array_leaves, make_model
from helpers.reference_systems import PAIR_COUPLING, Part, dataset, pair_field, write_h5

from phctl.ensemble import (
    band,
    calibration_scales,
    coverage,
    ensemble_metrics,
    predict_members,
    stack_members,
)
from phctl.errors import InvalidInputError
from phctl.metrics import evaluate
from phctl.models import PHNN, PHNNConfig
from phctl.simulation import to_float64

# ---- numerics ---------------------------------------------------------------------------------


@pytest.mark.slow
def test_stacked_members_predict_what_each_model_predicts(x64):
    models = [to_float64(make_model(s)) for s in range(3)]
    ensemble = stack_members(models)
    assert ensemble.size == 3
    assert any(ensemble.batched)
    for i, m in enumerate(models):  # member(i) gives back the model, leaf for leaf
        assert all(np.array_equal(a, b) for a, b in zip(array_leaves(ensemble.member(i)), array_leaves(m)))
    rng = np.random.default_rng(0)
    states = rng.normal(size=(4, 31, 2))
    controls = rng.normal(size=(4, 30, 1)) * 0.3
    predicted, one_step, power = predict_members(ensemble, states, controls, 0.05)
    assert predicted.shape == (3, 4, 31, 2)
    assert one_step.shape == (3, 120, 2)
    assert power.shape == (3,)
    metrics = ensemble_metrics(states, predicted, one_step, power)
    for i, m in enumerate(models):
        single, alone = evaluate(m, states, controls, 0.05)
        np.testing.assert_allclose(predicted[i], np.asarray(alone), rtol=1e-12, atol=1e-12)
        assert metrics["members"][i]["rollout_error"] == pytest.approx(single["rollout_error"], rel=1e-10)
        assert metrics["members"][i]["one_step_error"] == pytest.approx(single["one_step_error"], rel=1e-10)
    mean = predicted.mean(0)
    expected = np.linalg.norm(mean[:, 1:] - states[:, 1:], axis=-1).mean()
    assert metrics["rollout_error"] == pytest.approx(expected, rel=1e-12)
    assert metrics["spread"] == pytest.approx(predicted.std(0)[:, 1:].mean(), rel=1e-12)


def test_shared_leaves_are_kept_once_and_structures_must_match():
    a, b = make_model(0), make_model(1)
    same = stack_members([a, a, a])
    assert not any(same.batched)  # identical members: nothing to stack
    mixed = stack_members([a, b])
    assert all(np.shape(leaf)[0] == 2 for leaf, on in zip(array_leaves(mixed.stacked), mixed.batched) if on)
    other = PHNN(PHNNConfig(state_dim=2, control_dim=1, width=8), key=jax.random.PRNGKey(0))
    with pytest.raises(InvalidInputError, match="differ"):
        stack_members([a, other])
    with pytest.raises(InvalidInputError, match="at least one"):
        stack_members([])


def test_the_estimate_scales_with_the_disagreement_and_vanishes_without_it():
    from phctl.ensemble import estimate_errors

    a, b = make_model(0), make_model(1)
    x0, ones = np.random.default_rng(0).normal(size=(64, 2)) * 0.5, np.ones(2)
    agree = estimate_errors(stack_members([a, a]), x0, 0.05, 20, ones, ones)
    assert agree["one_step_error"] == 0.0
    assert agree["rollout_error"] == 0.0
    once = estimate_errors(stack_members([a, b]), x0, 0.05, 20, ones, ones)
    twice = estimate_errors(stack_members([a, b]), x0, 0.05, 20, 2 * ones, 3 * ones)
    assert once["one_step_error"] > 0
    assert twice["one_step_error"] == pytest.approx(2 * once["one_step_error"], rel=1e-6)
    assert twice["rollout_error"] == pytest.approx(3 * once["rollout_error"], rel=1e-6)


@pytest.mark.slow
def test_the_one_step_estimate_is_the_disagreement_along_the_mean_rollout(x64):
    """One step from every state the ensemble mean's rollout visits, by hand, per coordinate."""
    from phctl.ensemble import estimate_errors
    from phctl.metrics import one_step_predictions, predict_trajectories

    models = [to_float64(make_model(s)) for s in range(3)]
    K, T, dt = 8, 6, 0.05
    x0 = jax.numpy.asarray(np.random.default_rng(2).normal(size=(K, 2)) * 0.5)
    zeros = jax.numpy.zeros((K, T, models[0].control_dim))
    one_ratio, roll_ratio = np.array([2.0, 0.5]), np.array([0.25, 3.0])
    got = estimate_errors(stack_members(models), np.asarray(x0), dt, T, one_ratio, roll_ratio)

    rolled = np.stack([np.asarray(predict_trajectories(m, x0, zeros, dt)) for m in models])
    visited = jax.numpy.asarray(rolled.mean(0)[:, :-1].reshape(-1, 2))
    flat = jax.numpy.zeros((K * T, models[0].control_dim))
    one = np.stack([np.asarray(one_step_predictions(m, visited, flat, dt)) for m in models])
    expected_one = np.linalg.norm(one.std(0) * one_ratio, axis=-1).mean()
    expected_roll = np.linalg.norm(rolled.std(0)[:, 1:] * roll_ratio, axis=-1).mean()
    assert got["one_step_error"] == pytest.approx(expected_one, rel=1e-9)
    assert got["rollout_error"] == pytest.approx(expected_roll, rel=1e-9)
    # Not the disagreement at the initial states alone: the mean rollout moves away from them.
    at_start = np.stack([np.asarray(one_step_predictions(m, x0, zeros[:, 0], dt)) for m in models])
    assert abs(np.linalg.norm(at_start.std(0) * one_ratio, axis=-1).mean() - expected_one) > 1e-3 * expected_one


def _draws(rng, members: int, spread: np.ndarray, error: np.ndarray, shape=(50, 41, 3)):
    """Members scattered by ``spread`` around a centre that misses the truth by ``error``, per coordinate."""
    truth = rng.normal(size=shape)
    centre = truth + rng.normal(size=shape) * error
    predicted = centre[None] + rng.normal(size=(members, *shape)) * spread
    predicted[:, :, 0] = truth[:, 0]  # every member starts at the true initial state
    return truth, predicted


def test_calibration_makes_an_over_confident_band_cover_ninety_percent_of_fresh_draws():
    rng = np.random.default_rng(1)
    spread, error = np.array([0.1, 0.5, 0.02]), np.array([0.3, 0.2, 0.1])
    truth, predicted = _draws(rng, 20, spread, error)
    before = coverage(truth, predicted)
    scales = calibration_scales(truth, predicted)
    assert before < 0.8  # over-confident: the members agree more than they are right
    assert coverage(truth, predicted, scales=scales) == pytest.approx(0.9, abs=2e-3)  # by construction
    # The factor is about the ratio of the error to the band's width, per coordinate.
    assert scales[0] > scales[1]
    assert scales[2] > scales[1]
    fresh_truth, fresh = _draws(np.random.default_rng(2), 20, spread, error)
    assert 0.85 < coverage(fresh_truth, fresh, scales=scales) < 0.95
    # Units: a coordinate in other units has the same factor.
    factors = np.array([1e-3, 1.0, 250.0])
    np.testing.assert_allclose(calibration_scales(truth * factors, predicted * factors), scales, rtol=1e-9)


def test_band_and_coverage_by_hand():
    predicted = np.array([[[[0.0], [0.0]]], [[[0.0], [1.0]]], [[[0.0], [2.0]]]])  # 3 members, N=1, T=1, n=1
    centre, half = band(predicted)
    assert centre[0, 1, 0] == pytest.approx(1.0)
    assert half[0, 1, 0] == pytest.approx(0.9)  # the 5% and 95% quantiles of (0, 1, 2): 0.1 and 1.9
    assert coverage(np.array([[[0.0], [1.85]]]), predicted) == 1.0
    assert coverage(np.array([[[0.0], [1.95]]]), predicted) == 0.0
    assert coverage(np.array([[[0.0], [1.95]]]), predicted, scales=np.array([2.0])) == 1.0
    # No width and no error: the factor stays 1, and a true state on the band counts as inside.
    flat = np.zeros((3, 1, 2, 1))
    assert calibration_scales(np.zeros((1, 2, 1)), flat)[0] == 1.0


# ---- through the command line, on parts scipy simulated ------------------------------------------

PARTS = (Part("duffing", "linear", m=1.0, k=1.0, a=2.0, b=0.5), Part("cosh", "cubic", m=0.8, k=1.5, b=0.8))


@pytest.fixture(scope="module")
def scipy_parts(tmp_path_factory):
    d = tmp_path_factory.mktemp("ensembles")
    files = {}
    for i, p in enumerate(PARTS):
        files[f"train{i}"] = write_h5(d / f"part{i}.h5", *dataset(p.field, 2, 1, 12, 150, 0.02, 21 + i, [0]), 0.02)
        files[f"test{i}"] = write_h5(d / f"held{i}.h5", *dataset(p.field, 2, 1, 6, 150, 0.02, 31 + i, [0]), 0.02)
    comp = dataset(lambda x, u: pair_field(PARTS, x, u), 4, 2, 4, 150, 0.02, 41, [1])
    files["comp"] = write_h5(d / "comp.h5", *comp, 0.02)
    np.save(d / "C.npy", PAIR_COUPLING)
    files["C"] = d / "C.npy"
    return {"dir": d, **files}


def _objects(store) -> list[str]:
    return sorted(p.name for p in (store / "objects").rglob("*") if p.is_file())


@pytest.fixture(scope="module")
def trained(scipy_parts, tmp_path_factory):
    """A store of part ensembles, trained once for this module: a (3 members, calibrated on its held-out
    data), b (3, uncalibrated), two (2 of b's members) and single (b's first member); and what
    training a and b printed."""
    import contextlib
    import io

    from phctl.cli import main

    store = tmp_path_factory.mktemp("trained") / "store"
    common = ["--steps", "150", "--batch-size", "32", "--store", str(store), "-q"]
    runs = {
        "a": ["--data", scipy_parts["train0"], "--test", scipy_parts["test0"], "--seeds", "0-2"],
        "b": ["--data", scipy_parts["train1"], "--seeds", "0-2"],
    }
    printed = {}
    for name, args in runs.items():
        out, err = io.StringIO(), io.StringIO()
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            code = main(["train", *map(str, args), "--name", name, *common])
        assert code == 0, err.getvalue()
        printed[name] = (out.getvalue(), err.getvalue())
    # Two of b's members as an ensemble of its own, and one as a single model.
    from phctl.io.models import encode_ensemble, read_header
    from phctl.io.store import Store

    st = Store(store)
    members = read_header(st, st.resolve("b"))["members"]
    st.set_ref("two", st.put(encode_ensemble(members[:2], {})))
    st.set_ref("single", members[0])
    return {"store": store, "printed": printed}


def _copy(trained, tmp_path):
    import shutil

    return shutil.copytree(trained["store"], tmp_path / "store")


def test_ensembles_train_compose_roll_out_and_move_between_stores(cli, scipy_parts, trained, tmp_path):
    store = _copy(trained, tmp_path)
    out, err = trained["printed"]["a"]
    lines = out.split()
    assert len(lines) == 4  # three members, then the ensemble
    assert "calibrated the 90% band" in err
    code, out, _ = cli("store", "ls", "--json", "--store", store)
    rows = {tuple(r["names"]): r for r in map(json.loads, out.splitlines())}
    assert rows[("a",)]["kind"] == "ensemble"
    assert rows[("a",)]["members"] == 3
    assert rows[("a",)]["calibrated"]
    assert rows[("b",)]["calibrated"] is False
    assert rows[("a-1",)]["kind"] == "phnn"
    code, out, err = cli("store", "show", "a", "--store", store)
    assert json.loads(out)["members"] == lines[:3]

    # b has no calibration: the composite's band is the raw one, and compose says which part lacks it
    code, out, err = cli("compose", "a", "b", "--coupling", scipy_parts["C"], "--name", "raw", "--store", store)
    assert code == 0, err
    assert "uncalibrated: b" in err
    code, out, err = cli("calibrate", "b", "--data", scipy_parts["test1"], "--store", store)
    assert code == 0, err
    code, out, err = cli("compose", "a", "b", "--coupling", scipy_parts["C"], "--name", "ab", "--store", store)
    assert code == 0, err
    ensemble = out.split()[-1]
    header = json.loads(cli("store", "show", "ab", "--store", store)[1])
    assert header["kind"] == "ensemble"
    assert len(header["members"]) == 3
    assert (
        header["calibration"]["scales"][:2]
        == json.loads(cli("store", "show", "a", "--store", store)[1])["calibration"]["scales"]
    )
    for i, member in enumerate(header["members"]):  # member i is built from member i of each part
        composite = json.loads(cli("store", "show", member, "--store", store)[1])
        assert composite["submodels"] == [
            lines[i],
            json.loads(cli("store", "show", f"b-{i}", "--store", store)[1])["hash"],
        ]

    out_file = tmp_path / "pred.h5"
    code, out, err = cli(
        "rollout", "ab", "--data", scipy_parts["comp"], "--json", "--out", out_file, "--members", "--store", store
    )
    assert code == 0, err
    metrics = json.loads(out)
    assert metrics["model"] == ensemble
    assert metrics["calibrated"] is True
    assert len(metrics["members"]) == 3
    assert 0 <= metrics["coverage_90_uncalibrated"] <= metrics["coverage_90"] <= 1  # calibration widens the band
    assert metrics["spread"] > 0
    with h5py.File(out_file) as f:
        members, mean, std = array(f, "member_states"), array(f, "states"), array(f, "states_std")
        lower, upper = array(f, "band_lower"), array(f, "band_upper")
    np.testing.assert_allclose(mean, members.mean(0), rtol=1e-12)
    np.testing.assert_allclose(std, members.std(0), rtol=1e-12)
    assert np.all(lower <= upper)
    with h5py.File(scipy_parts["comp"]) as f:
        truth = array(f, "states")
    inside = (truth >= lower - 1e-12) & (truth <= upper + 1e-12)
    assert inside[:, 1:].mean() == pytest.approx(metrics["coverage_90"], abs=1e-9)
    code, out, _ = cli("rollout", "ab", "--data", scipy_parts["comp"], "--json", "--store", store)
    assert json.loads(out)["one_step_error"] == metrics["one_step_error"]  # the same program, the same bits

    # fit-coupling fits each member's C from the same transitions: member i's C is what fitting
    # a-i and b-i alone gives.
    code, out, err = cli("fit-coupling", "a", "b", "--data", scipy_parts["comp"], "--name", "fitted", "--store", store)
    assert code == 0, err
    assert "mean +- std over 3 members" in err
    fitted = json.loads(cli("store", "show", "fitted", "--store", store)[1])
    for i in (0, 2):
        code, out, _ = cli(
            "fit-coupling", f"a-{i}", f"b-{i}", "--data", scipy_parts["comp"], "--name", f"alone{i}", "--store", store
        )
        assert code == 0
        alone = json.loads(cli("store", "show", f"alone{i}", "--store", store)[1])
        member = json.loads(cli("store", "show", fitted["members"][i], "--store", store)[1])
        assert member["coupling"] == alone["coupling"]
        assert member["submodels"] == alone["submodels"]

    # estimate: from the parts alone, reproducible, and of the order of the measured errors
    code, out, err = cli("estimate", "ab", "--steps", "50", "--states", "64", "--json", "--store", store)
    assert code == 0, err
    estimate = json.loads(out)
    assert cli("estimate", "ab", "--steps", "50", "--states", "64", "--json", "--store", store)[1] == out
    assert estimate["model"] == ensemble
    assert 0 < estimate["one_step_error"] < estimate["rollout_error"]
    assert 0.1 < estimate["one_step_error"] / metrics["one_step_error"] < 10
    for ref in ("a", "alone0", "raw"):  # a part's ensemble, a single composite, parts without calibration
        code, _, err = cli("estimate", ref, "--store", store)
        assert code == 3, (ref, err)
        assert len(err.strip().splitlines()) == 1

    # The ensemble moves as one: its composites and their submodels come with it.
    bundle, fresh = tmp_path / "ab.tar", tmp_path / "fresh"
    assert cli("store", "export", "ab", "--out", bundle, "--store", store)[0] == 0
    assert cli("store", "import", bundle, "--store", fresh)[0] == 0
    code, out, _ = cli("rollout", "ab", "--data", scipy_parts["comp"], "--json", "--store", fresh)
    assert code == 0
    assert json.loads(out)["rollout_error"] == metrics["rollout_error"]
    # gc keeps what an ensemble reaches, even when no name points at its members.
    unnamed = ("a-0", "a-1", "a-2", "b-0", "b-1", "b-2", "raw", "fitted", "alone0", "alone2")
    assert cli("store", "unname", *unnamed, "--store", store)[0] == 0
    kept = _objects(store)
    code, out, _ = cli("store", "gc", "--store", store)
    assert code == 0
    assert cli("store", "verify", "--store", store)[0] == 0
    code, out, _ = cli("rollout", "ab", "--data", scipy_parts["comp"], "--json", "--store", store)
    assert code == 0
    assert json.loads(out)["rollout_error"] == metrics["rollout_error"]
    assert len(_objects(store)) < len(kept)  # the uncalibrated raw ensemble and its composites went


def test_ensemble_refusals_write_nothing(cli, scipy_parts, trained, tmp_path):
    store = _copy(trained, tmp_path)
    before = _objects(store)
    refs = set((store / "refs").iterdir())
    cases = [
        (("compose", "a", "two", "--coupling", scipy_parts["C"], "--name", "x"), 3, "different sizes"),
        (("calibrate", "single", "--data", scipy_parts["test1"]), 3, "not an ensemble"),
        (("calibrate", "a", "--data", scipy_parts["comp"]), 3, "dimension"),
        (("rollout", "single", "--data", scipy_parts["test1"], "--members"), 2, "--members needs an ensemble"),
        (("rollout", "a", "--data", scipy_parts["test0"], "--devices", "2"), 2, "--devices"),
    ]
    for args, exit_code, message in cases:
        code, out, err = cli(*args, "--store", store)
        assert code == exit_code, (args, err)
        assert message in err, err
        assert len(err.strip().splitlines()) == 1, err
    assert _objects(store) == before
    assert set((store / "refs").iterdir()) == refs
    # A single model beside an ensemble is shared by every member (the documented rule).
    code, out, err = cli("compose", "a", "single", "--coupling", scipy_parts["C"], "--name", "shared", "--store", store)
    assert code == 0, err
    header = json.loads(cli("store", "show", "shared", "--store", store)[1])
    single = json.loads(cli("store", "show", "single", "--store", store)[1])["hash"]
    assert all(
        json.loads(cli("store", "show", m, "--store", store)[1])["submodels"][1] == single for m in header["members"]
    )
    # A member gone from the store: the ensemble is damaged (exit 5), said in one line.
    member = json.loads(cli("store", "show", "a-1", "--store", store)[1])["hash"]
    path = store / "objects" / member[:2] / member[2:]
    path.chmod(0o644)
    path.unlink()
    code, _, err = cli("rollout", "a", "--data", scipy_parts["test0"], "--store", store)
    assert code == 5
    assert "missing" in err
    assert len(err.strip().splitlines()) == 1


def test_a_composite_takes_its_parts_factors_and_their_geometric_mean_where_a_part_has_none(tmp_path):
    from phctl.io.models import encode_ensemble
    from phctl.io.store import Store
    from phctl.workflows.ensembles import Resolution, parts_calibration

    st = Store(tmp_path / "store")
    calibrated = st.put(encode_ensemble(["0" * 64], {}, {"scales": [2.0, 8.0]}))
    raw = st.put(encode_ensemble(["1" * 64], {}))
    st.set_ref("cal", calibrated)
    st.set_ref("raw", raw)
    calibration, missing = parts_calibration(Resolution.of(st, ["cal", None, "cal"]), ["cal", None, "cal"], [2, 1, 2])
    assert missing == []
    assert calibration is not None
    assert calibration["scales"] == pytest.approx([2.0, 8.0, 4.0, 2.0, 8.0])  # sqrt(2 * 8) for the known part
    assert parts_calibration(Resolution.of(st, ["cal", "raw"]), ["cal", "raw"], [2, 2]) == (None, ["raw"])


def test_a_part_joined_to_a_less_certain_part_takes_its_factor(tmp_path):
    from phctl.io.models import encode_ensemble
    from phctl.io.store import Store
    from phctl.systems import SparseCoupling
    from phctl.workflows.ensembles import Resolution, coupled_parts, parts_calibration

    st = Store(tmp_path / "store")
    st.set_ref("wide", st.put(encode_ensemble(["0" * 64], {}, {"scales": [2.0, 8.0]})))
    st.set_ref("narrow", st.put(encode_ensemble(["1" * 64], {}, {"scales": [1.0, 3.0]})))
    dims = [2, 1, 2]
    through_known = np.zeros((5, 5))  # narrow - known - wide, as the motor, shaft and arm
    through_known[1, 2], through_known[2, 4] = 1.0, -1.0
    through_known -= through_known.T
    direct = np.zeros((5, 5))
    direct[1, 3] = 0.5
    direct -= direct.T
    assert coupled_parts([through_known], dims) == [{1}, {0, 2}, {1}]
    assert coupled_parts([direct], dims) == [{2}, set(), {0}]
    geometric = (1 * 3 * 2 * 8) ** 0.25
    calibration, _ = parts_calibration(
        Resolution.of(st, ["narrow", None, "wide"]), ["narrow", None, "wide"], dims, [through_known]
    )
    assert calibration is not None
    assert calibration["scales"] == pytest.approx([1.0, 3.0, geometric, 2.0, 8.0])  # a known part passes nothing on
    calibration, _ = parts_calibration(
        Resolution.of(st, ["narrow", None, "wide"]), ["narrow", None, "wide"], dims, [through_known, direct]
    )
    assert calibration is not None
    assert calibration["scales"] == pytest.approx([8.0, 8.0, geometric, 3.0, 8.0])  # any member's C joins them
    sparse = SparseCoupling.from_dense(direct)
    assert coupled_parts([sparse], dims) == coupled_parts([direct], dims)


@pytest.mark.slow  # 11 s: three fits compiled; an opt-in that did not help (benchmarks/README.md, "Ensembles")
def test_bootstrap_draws_each_seed_its_own_resample_reproducibly():
    import dataclasses

    from helpers.training import TRANSITIONS_CONFIG, TRANSITIONS_OPTIONS, transitions

    from phctl.training import fit, fit_ensemble, init_model

    data = transitions()
    plain = dataclasses.replace(TRANSITIONS_OPTIONS, steps=40)
    bagged = dataclasses.replace(plain, bootstrap=True)
    assert "bootstrap" not in plain.to_json()  # left out at its default: models keep their hashes
    assert bagged.to_json()["bootstrap"] is True
    model = init_model(TRANSITIONS_CONFIG, 0)
    a = fit(model, data, 0.01, bagged).model
    b = fit(model, data, 0.01, bagged).model
    c = fit(model, data, 0.01, plain).model
    assert all(np.array_equal(x, y) for x, y in zip(array_leaves(a), array_leaves(b)))
    assert not all(np.array_equal(x, y) for x, y in zip(array_leaves(a), array_leaves(c)))
    # In an ensemble each member draws from its own seed's resample, as it would alone.
    members = fit_ensemble([init_model(TRANSITIONS_CONFIG, s) for s in (0, 1)], data, 0.01, bagged, [0, 1])
    assert all(np.array_equal(x, y) for x, y in zip(array_leaves(members[0].model), array_leaves(a)))

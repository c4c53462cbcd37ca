"""--max-memory: `estimate` and an ensemble's `rollout` predict their trajectories in chunks under a
bound, and give the figures of one chunk.

What the chunking permits exactly: the host's work (mean, standard deviation, band, every member's
error norms) is done per trajectory, so a summary put together from chunks is the same bits as
one of the whole set. The device's is not: XLA's matrix products over a batch of another size may
round differently in float32 (by an ulp of a state, 1e-7), so the figures of several chunks agree
with one chunk's to FLOAT32 (relative), and a figure that is a difference of nearly equal terms
about 0 (max_power_violation) to 1e-6 absolute. Below one trajectory's share, the bound is a
usage error that says the least bound that works; a single model ignores it.
"""

from __future__ import annotations

import json

import h5py
import numpy as np
import pytest
from helpers import S1, S2
from helpers.h5 import array
from helpers.models import make_model

from phctl._runtime.memory import DEFAULT_MAX_MEMORY, chunk_size, format_bytes, parse_bytes
from phctl.ensemble import (
    estimate_bytes,
    predict_members,
    rollout_bytes,
    stack_members,
    summarise,
    summarise_members,
    summary_metrics,
)
from phctl.errors import UsageError

FLOAT32 = 1e-5  # relative: float32 rounding of a batch of another size, carried through a rollout


# ---- the bound's arithmetic ----------------------------------------------------------------------


@pytest.mark.parametrize(
    ("text", "count"),
    [("2G", 2 * 2**30), ("2GB", 2 * 2**30), ("2gib", 2 * 2**30), ("512M", 2**29), ("1.5K", 1536), ("1000", 1000)],
)
def test_bounds_are_bytes_with_binary_suffixes(text, count):
    assert parse_bytes(text) == count
    assert parse_bytes("2G") == DEFAULT_MAX_MEMORY


@pytest.mark.parametrize("text", ["", "lots", "-1", "0", "1e9", "2X", "nan", "0.0001"])
def test_other_bounds_are_usage_errors(text):
    with pytest.raises(UsageError, match="max_memory"):
        parse_bytes(text)


def test_the_least_bound_said_is_enough_and_chunks_are_even():
    for n in (1, 900, 1023, 1025, 29_280, 3 * 2**20 + 7, 2**30 + 1, 7 * 2**40 - 3):
        assert n <= parse_bytes(format_bytes(n, up=True)) < 1.11 * n + 1
    assert chunk_size(10, 100, 10**9, unit="trajectory", detail="") == 10  # everything fits: one chunk
    assert chunk_size(10, 100, 400, unit="trajectory", detail="") == 4  # 3 chunks of 4, not 4 + 4 + 2... evened
    assert chunk_size(10, 100, 500, unit="trajectory", detail="") == 5
    assert chunk_size(10, 100, 100, unit="trajectory", detail="") == 1
    with pytest.raises(UsageError, match=r"less than one trajectory needs \(3 members: about 101\); give at least 101"):
        chunk_size(10, 101, 100, unit="trajectory", detail="3 members")


# ---- the library: chunks against the whole set -----------------------------------------------------


def test_a_summary_put_together_from_chunks_is_the_same_bits():
    rng = np.random.default_rng(0)
    M, N, T, n = 5, 7, 12, 3
    states = rng.normal(size=(N, T + 1, n))
    predicted = states + 0.1 * rng.normal(size=(M, N, T + 1, n))
    one_step = states[:, 1:].reshape(-1, n) + 0.1 * rng.normal(size=(M, N * T, n))
    power = rng.normal(size=M)
    whole = summarise(states, predicted, one_step, power, keep_members=True)
    parts = [
        summarise(states[a:b], predicted[:, a:b], one_step[:, a * T : b * T], power, keep_members=True)
        for a, b in ((0, 3), (3, 6), (6, 7))
    ]
    for name in ("mean", "std", "centre", "half", "one_step_mean", "rollout_norms", "one_step_norms", "members"):
        axis = 1 if name in ("rollout_norms", "one_step_norms", "members") else 0  # those have the member axis first
        assert np.array_equal(np.concatenate([getattr(p, name) for p in parts], axis=axis), getattr(whole, name))
    assert whole.members is not None
    assert np.array_equal(whole.members, predicted)  # left in order


def _models(count=3):
    return stack_members([make_model(s) for s in range(count)])


def _close(got: dict, want: dict) -> None:
    for key, value in want.items():
        if key == "max_power_violation":
            assert got[key] == pytest.approx(value, abs=1e-6)
        elif key == "members":
            for a, b in zip(got[key], value):
                _close(a, b)
        else:
            assert got[key] == pytest.approx(value, rel=FLOAT32), key


@pytest.mark.slow
def test_chunked_members_give_the_whole_sets_figures():
    # measured data: a time step per transition, ragged trajectories (the padded last chunk repeats
    # the last trajectory's steps and mask)
    ensemble = _models()
    rng = np.random.default_rng(1)
    N, T = 7, 30
    states = rng.normal(size=(N, T + 1, 2)).astype(np.float32)
    controls = (0.3 * rng.normal(size=(N, T, 1))).astype(np.float32)
    dt = rng.uniform(0.03, 0.07, size=(N, T)).astype(np.float32)
    mask = (np.arange(T)[None, :] < rng.integers(10, T + 1, size=N)[:, None]).astype(float)
    scales = np.array([1.5, 2.0])
    whole = summarise_members(ensemble, states, controls, dt, mask, keep_members=True)
    # one chunk is the program the whole set always ran: the same bits as predict_members
    held = summarise(states, *predict_members(ensemble, states, controls, dt, mask), keep_members=True)
    for name in ("mean", "std", "centre", "half", "one_step_mean", "rollout_norms", "one_step_norms", "members"):
        assert np.array_equal(getattr(whole, name), getattr(held, name)), name
    got = summarise_members(ensemble, states, controls, dt, mask, chunk=3, keep_members=True)  # 3 + 3 + 1 (padded)
    _close(
        summary_metrics(states, got, mask=mask, scales=scales), summary_metrics(states, whole, mask=mask, scales=scales)
    )
    assert whole.members is not None
    scale = np.abs(whole.members).max()
    for name in ("mean", "std", "centre", "half", "one_step_mean", "members"):
        np.testing.assert_allclose(getattr(got, name), getattr(whole, name), rtol=0, atol=FLOAT32 * scale)
    np.testing.assert_allclose(got.power, whole.power, rtol=0, atol=1e-6)  # each member's largest, over the chunks


# ---- the command line ------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def ensembles(tmp_path_factory):
    """A store with part ensembles sub1, sub2 (3 untrained members each, as train --seeds records
    them: the parts' states and a calibration with error ratios, here made up), their composite
    ensemble "ab" and a single model "one", and composite data. Nothing is trained: what is tested
    is how the members' predictions are put together, not how good they are."""
    import jax

    from phctl.cli import main
    from phctl.io.hdf5 import read_trajectories
    from phctl.io.models import encode_ensemble, encode_phnn
    from phctl.io.store import Store
    from phctl.models import PHNN, PHNNConfig
    from phctl.workflows.ensembles import state_statistics

    d = tmp_path_factory.mktemp("memory")
    store = str(d / "store")

    def ok(*args):
        assert main([str(a) for a in args]) == 0, args

    ok("simulate", d / "s1.h5", "-s", S1, "--trajectories", 4, "--steps", 40, "--seed", 1)
    ok("simulate", d / "s2.h5", "-s", S2, "--trajectories", 4, "--steps", 40, "--seed", 2)
    ok("chain-coupling", 2, d / "C.npy")
    ok("simulate", d / "c.h5", "-s", S1, "-s", S2, "--coupling", d / "C.npy", "--trajectories", 5, "--steps", 40,
       "--control", "sine", "--control-on", 2, "--seed", 3)  # fmt: skip
    st = Store(store)
    for i in (1, 2):
        members = [PHNN(PHNNConfig(2, 1), key=jax.random.PRNGKey(10 * i + s)) for s in range(3)]
        hashes = [st.put(encode_phnn(m, {"seed": s})) for s, m in enumerate(members)]
        provenance = {"seeds": [0, 1, 2], **state_statistics(read_trajectories(d / f"s{i}.h5"))}
        calibration = {"level": 0.9, "scales": [2.0, 3.0], "one_step_ratio": [1.5, 2.0], "rollout_ratio": [1.2, 0.8]}
        st.set_ref(f"sub{i}", st.put(encode_ensemble(hashes, provenance, calibration)))
        if i == 1:
            st.set_ref("one", hashes[0])
    ok("compose", "sub1", "sub2", "--coupling", d / "C.npy", "--name", "ab", "--store", store)
    return {"dir": d, "store": store, "data": d / "c.h5"}


def _figures(out: str) -> dict:
    figures = json.loads(out)
    figures.pop("model")
    figures.pop("data", None)
    return figures


def _least(err: str) -> str:
    """The least bound a usage error says."""
    assert len(err.strip().splitlines()) == 1, err
    assert "--max-memory 1K is less than one" in err
    least = err.strip().rsplit("give at least ", 1)[1]
    assert parse_bytes(least) > 1024
    return least


@pytest.mark.slow
def test_rollout_in_chunks_gives_the_figures_and_files_of_one(cli, ensembles, tmp_path):
    store, data = ensembles["store"], ensembles["data"]
    args = ("rollout", "ab", "--data", data, "--json", "--members", "--store", store)
    code, out, err = cli(*args, "--out", tmp_path / "whole.h5")
    assert code == 0, err
    assert "chunks" not in err
    assert cli(*args, "--max-memory", "2G")[1] == out  # the default: one chunk, the same bits
    # below one trajectory: a usage error that says the least bound, and nothing written
    code, stdout, err = cli(*args, "--out", tmp_path / "chunked.h5", "--max-memory", "1K")
    assert (code, stdout) == (2, ""), err
    assert not (tmp_path / "chunked.h5").exists()
    least = _least(err)
    assert parse_bytes(least) >= rollout_bytes(3, 40, 4, 4)  # 3 members x 41 states x 4 coordinates, float32
    code, chunked, err = cli(*args, "--out", tmp_path / "chunked.h5", "--max-memory", least)
    assert code == 0, err
    assert "the members predict 5 chunks of 1 trajectories" in err
    _close(_figures(chunked), _figures(out))
    with h5py.File(tmp_path / "whole.h5") as a, h5py.File(tmp_path / "chunked.h5") as b:
        for name in ("states", "states_std", "band_lower", "band_upper", "member_states"):
            want = array(a, name)
            np.testing.assert_allclose(array(b, name), want, rtol=0, atol=FLOAT32 * np.abs(want).max())


@pytest.mark.slow
def test_estimate_in_chunks_gives_the_figures_of_one(cli, ensembles):
    args = ("estimate", "ab", "--states", 10, "--steps", 30, "--json", "--store", ensembles["store"])
    code, out, err = cli(*args)
    assert code == 0, err
    code, stdout, err = cli(*args, "--max-memory", "1K")
    assert (code, stdout) == (2, ""), err
    assert parse_bytes(_least(err)) >= estimate_bytes(3, 30, 4, 4)
    code, chunked, err = cli(*args, "--max-memory", 3 * estimate_bytes(3, 30, 4, 4))
    assert code == 0, err
    assert "the members predict 4 chunks of 3 initial states" in err  # 3 + 3 + 3 + 1, padded
    want, got = _figures(out), _figures(chunked)
    assert (got["states"], got["steps"]) == (want["states"], want["steps"])
    for key in ("one_step_error", "rollout_error", "spread"):
        assert got[key] == pytest.approx(want[key], rel=FLOAT32)


@pytest.mark.parametrize("bad", ["lots", "0", "-5M", "2X"])
def test_a_bound_that_is_no_number_of_bytes_is_a_usage_error(cli, bad):
    code, stdout, err = cli("estimate", "ab", "--store", "nowhere", "--max-memory", bad)
    assert (code, stdout, len(err.strip().splitlines())) == (2, "", 1), err
    assert "--max-memory" in err


def test_a_single_model_ignores_the_bound(cli, ensembles):
    store, data = ensembles["store"], ensembles["dir"] / "s1.h5"  # one of sub1's members, on its own part's data
    args = ("rollout", "one", "--data", data, "--json", "--store", store)
    code, out, err = cli(*args)
    assert code == 0, err
    assert cli(*args, "--max-memory", "1")[1] == out

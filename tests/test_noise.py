"""Measurement noise on simulated data: noisy states written, the truth kept beside them,
and evaluation against the truth."""

import json

import h5py
import numpy as np
from helpers import S1, h5


def test_noise_is_added_to_the_measurements_only(cli, tmp_path):
    clean, noisy = tmp_path / "clean.h5", tmp_path / "noisy.h5"
    common = ("-s", S1, "--trajectories", "20", "--steps", "200", "--control", "sine", "--seed", "3")
    assert cli("simulate", clean, *common)[0] == 0
    assert cli("simulate", noisy, *common, "--noise", "0.01")[0] == 0
    with h5py.File(clean) as a, h5py.File(noisy) as b:
        assert "states_clean" not in a
        assert "noise_std" not in a.attrs
        np.testing.assert_array_equal(h5.array(b, "states_clean"), h5.array(a, "states"))  # the same truth
        np.testing.assert_array_equal(h5.array(b, "controls"), h5.array(a, "controls"))
        residual = h5.array(b, "states") - h5.array(b, "states_clean")
        assert h5.number(b, "noise_std") == 0.01
    assert abs(residual.std() - 0.01) < 0.0003  # 8,040 samples: a 3% band is about 4 standard errors
    assert abs(residual.mean()) < 0.0003
    assert abs(np.corrcoef(residual[:, :-1].ravel(), residual[:, 1:].ravel())[0, 1]) < 0.05  # white


def test_rollout_against_the_clean_states(cli, small_data, tmp_path):
    noisy = tmp_path / "noisy.h5"
    assert (
        cli("simulate", noisy, "-s", S1, "--trajectories", "6", "--steps", "60", "--noise", "0.02", "--seed", "5")[0]
        == 0
    )
    store = ("--store", small_data["store"])
    code, out, err = cli("rollout", "m1", "--data", noisy, "--json", *store)
    assert code == 0, err
    measured = json.loads(out)
    code, out, err = cli("rollout", "m1", "--data", noisy, "--json", "--against", "clean", *store)
    assert code == 0, err
    truth = json.loads(out)
    # Noise of std 0.02 on both states of a step adds about 0.02 * 2 to every measured difference.
    assert measured["identity_one_step_error"] > truth["identity_one_step_error"] + 0.02
    assert truth["one_step_error"] < measured["one_step_error"]
    code, _, err = cli("rollout", "m1", "--data", small_data["dir"] / "s1.h5", "--against", "clean", *store)
    assert code == 3
    assert "no clean states" in err
    assert len(err.strip().splitlines()) == 1


def test_bad_noise_is_refused(cli, tmp_path):
    code, _, err = cli("simulate", tmp_path / "x.h5", "-s", S1, "--noise", "-0.1")
    assert code == 2
    assert "--noise must be a finite number >= 0" in err
    assert not (tmp_path / "x.h5").exists()

"""The paper's setup end to end, against the acceptance targets of the core issue (about 40 s)."""

import json

import numpy as np
import pytest
from helpers import S1, S2, cli_power_rounding


@pytest.mark.slow  # the paper's acceptance checks end to end, 60-90 s; examples/paper_experiment.sh runs them too
def test_paper_setup(cli, tmp_path):
    w, store = tmp_path, ("--store", tmp_path / "store")
    sims = [
        ("s1_train", ["-s", S1, "--seed", "11"]),
        ("s1_test", ["-s", S1, "--trajectories", "20", "--seed", "12"]),
        ("s2_train", ["-s", S2, "--control", "sine", "--seed", "13"]),
        ("s2_test", ["-s", S2, "--trajectories", "20", "--control", "sine", "--seed", "14"]),
    ]
    for name, args in sims:
        assert cli("simulate", w / f"{name}.h5", *args)[0] == 0
    assert cli("chain-coupling", "2", w / "C2.npy")[0] == 0
    assert cli("chain-coupling", "10", w / "C10.npy")[0] == 0
    composite = ["-s", S1, "-s", S2, "--coupling", w / "C2.npy", "--control", "sine", "--control-on", "2"]
    assert cli("simulate", w / "c_test.h5", *composite, "--trajectories", "20", "--seed", "15")[0] == 0
    assert cli("simulate", w / "c_fit.h5", *composite, "--trajectories", "5", "--seed", "16")[0] == 0
    assert (
        cli(
            "simulate",
            w / "chain.h5",
            "-s",
            f"9*{S1}",
            "-s",
            S2,
            "--coupling",
            w / "C10.npy",
            "--trajectories",
            "20",
            "--steps",
            "2000",
            "--control",
            "sine",
            "--control-on",
            "10",
            "--seed",
            "17",
        )[0]
        == 0
    )
    for i in (1, 2):
        assert cli("train", "--data", w / f"s{i}_train.h5", "--name", f"sub{i}", "-q", *store)[0] == 0
    assert cli("compose", "sub1", "sub2", "--coupling", w / "C2.npy", "--name", "known", *store)[0] == 0
    assert cli("compose", *["sub1"] * 9, "sub2", "--coupling", w / "C10.npy", "--name", "chain", *store)[0] == 0

    def metrics(ref, data):
        code, out, err = cli("rollout", ref, "--data", w / f"{data}.h5", "--json", *store)
        assert code == 0, err
        return json.loads(out)

    for ref, data, limit, terms in (
        ("sub1", "s1_test", 0.02, 3),
        ("sub2", "s2_test", 0.02, 3),
        ("known", "c_test", 0.05, 6),
    ):
        m = metrics(ref, data)
        assert m["one_step_error"] < limit * m["identity_one_step_error"], (ref, m)
        # Passive up to float32 rounding: where the learned R is ~0 (R on the momenta only, cubic
        # damping near p = 0) grad H . f - y . u is rounding around 0, of either sign.
        assert m["max_power_violation"] <= cli_power_rounding(m, terms), ref
    m = metrics("chain", "chain")
    assert m["one_step_error"] < 0.05 * m["identity_one_step_error"]
    assert m["rollout_error"] < 0.10 * m["mean_state_norm"]

    C = np.load(w / "C2.npy")
    errors = []
    for seed in range(5):
        assert (
            cli(
                "fit-coupling",
                "sub1",
                "sub2",
                "--data",
                w / "c_fit.h5",
                "--seed",
                seed,
                "--out",
                w / f"C_{seed}.npy",
                *store,
            )[0]
            == 0
        )
        errors.append(np.abs(np.load(w / f"C_{seed}.npy") - C))
    errors = np.stack(errors)
    assert np.median(errors, axis=0).max() <= 1.2e-2
    assert errors.max() <= 3e-2

    # The state-dependent term C_phi(x), learned by gradient descent from all transitions of the
    # same composite data, reaches a one-step error within 3x of the least-squares fit and under
    # 1% of the identity predictor's. (With R on the momenta the constant fit got 2-3x better,
    # 3.9e-5 here; 2,000 Adam steps of C_phi stop near 8.8e-5.)
    code, out, err = cli(
        "fit-coupling",
        "sub1",
        "sub2",
        "--data",
        w / "c_fit.h5",
        "--state-dependent",  # the default 5,000 Adam steps: 2,000 reach 3.7x of least squares, since the parts improved
        "--name",
        "state",
        "-q",
        *store,
    )
    assert code == 0, err
    assert cli("fit-coupling", "sub1", "sub2", "--data", w / "c_fit.h5", "--name", "lstsq", *store)[0] == 0
    state, lstsq = metrics("state", "c_test"), metrics("lstsq", "c_test")
    assert state["one_step_error"] <= 3 * lstsq["one_step_error"], (state, lstsq)
    assert state["one_step_error"] <= 0.01 * state["identity_one_step_error"], state
    assert state["max_power_violation"] <= cli_power_rounding(state, terms=4 + 2)  # the pair: zero, rounded

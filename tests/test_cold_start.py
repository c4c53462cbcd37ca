"""A cold command compiles a few whole programs, not one per eager operation (counted from
JAX's compile log in a fresh process, so that nothing an earlier test compiled is reused)."""

import os

import pytest
from helpers.scripts import last_json, run_script

# Scalars optimistix and lineax convert while Levenberg-Marquardt is traced (about 0.01 s each;
# four in a default train, whose H has a quadratic part): not phctl's eager numerics, and cached like the rest.
LIBRARY_CONSTANTS = {"convert_element_type", "stage"}

# What each command compiles: (the programs that must be there, the most there may be).
# `stage` is Equinox's tree_deserialise_leaves lifting one scalar (jnp.array(0)) as it decodes a
# stored model.
COMMANDS = {
    "train": (
        lambda d, st: ["train", "--data", d / "s1.h5", "--steps", "20", "--store", st, "-q"],
        # the model's initialisation (with the linear start's Levenberg-Marquardt), the
        # optimiser's, the training block, and after training the one-step and identity errors
        # with the samples the identifiability check averages, and the check against the start
        {"_init_program", "_optimiser_init", "_block", "_trained_report"},
    ),
    "train --no-quadratic": (
        lambda d, st: ["train", "--data", d / "s1.h5", "--steps", "20", "--store", st, "-q", "--no-quadratic"],
        {"_init_program", "_optimiser_init", "_block", "_trained_report"},
    ),
    "fit-coupling": (
        lambda d, st: ["fit-coupling", "m1", "m2", "--data", d / "c.h5", "--store", st, "-q"],
        {"_gradients_and_drift", "_gauss_newton_step"},  # least squares' inputs; one Gauss-Newton step
    ),
    "bound": (
        lambda d, st: ["bound", "pair", "--data", d / "c.h5", "--store", st, "--json"],
        {"_pointwise_jit"},  # every term of Theorem 1 at every sampled state
    ),
    "rollout": (
        lambda d, st: ["rollout", "pair", "--data", d / "c.h5", "--store", st, "--json"],
        {"_rollout_program", "_data_metrics"},  # the rollout with its scores; the data's one-step metrics
    ),
}


@pytest.fixture(scope="module")
def pair(small_data):
    from phctl.cli import main

    d, store = small_data["dir"], small_data["store"]
    args = ["compose", "m1", "m2", "--coupling", str(d / "C.npy"), "--name", "pair", "--store", str(store)]
    assert main(args) == 0
    return small_data


@pytest.mark.parametrize("command", COMMANDS)
def test_a_cold_command_compiles_at_most_four_programs(pair, tmp_path, command):
    args, expected = COMMANDS[command]
    store = pair["store"]
    if command.startswith("train"):
        store = tmp_path / "store"  # a new model: nothing of the shared store is touched
    p = run_script("count_compiles.py", *args(pair["dir"], store), env={**os.environ, "PHCTL_COMPILATION_CACHE": "off"})
    result = last_json(p)
    assert result["code"] == 0, p.stderr[-2000:]
    names = {name.removeprefix("jit(").removesuffix(")") for name in result["programs"]}
    assert expected <= names, result["programs"]
    ours = [p for p in result["programs"] if p.removeprefix("jit(").removesuffix(")") not in LIBRARY_CONSTANTS]
    assert len(ours) <= 4, result["programs"]
    quadratic = command == "train"  # the default train: a quadratic H started by Levenberg-Marquardt
    assert len(result["programs"]) <= (8 if quadratic else 4), result["programs"]

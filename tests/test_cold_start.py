"""A cold command compiles a few whole programs, not one per eager operation (counted from
JAX's compile log in a fresh process, so that nothing an earlier test compiled is reused)."""

from typing import Any

import equinox as eqx
import jax
import numpy as np
import pytest
from helpers.scripts import cold, last_json, run_script

# `stage` is Equinox's tree_deserialise_leaves lifting one scalar (jnp.array(0)) as it decodes a
# stored model: not phctl's eager numerics, and cached like the rest.
LIBRARY_CONSTANTS = {"stage"}

# What each command compiles: the programs that must be there (at most 4 of phctl's in all).
COMMANDS = {
    "train": (
        lambda d, st: ["train", "--data", d / "s1.h5", "--steps", "20", "--store", st, "-q"],
        # the model's initialisation, the linear start's residuals and Jacobian (its
        # Levenberg-Marquardt runs on the host), the training block, and after training the
        # one-step and identity errors with the samples the identifiability check averages,
        # and the check against the start
        {"_init_program", "_residuals_and_jacobian", "_block", "trained_report"},
    ),
    "train in blocks": (  # the report compiles on a worker thread beside the second block: once
        lambda d, st: [
            "train",
            "--data",
            d / "s1.h5",
            "--steps",
            "20",
            "--checkpoint-every",
            "10",
            "--store",
            st,
            "-q",
        ],
        {"_init_program", "_residuals_and_jacobian", "_block", "trained_report"},
    ),
    "train --no-quadratic": (
        lambda d, st: ["train", "--data", d / "s1.h5", "--steps", "20", "--store", st, "-q", "--no-quadratic"],
        {"_init_program", "_block", "trained_report"},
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
        {"rollout_program", "_data_metrics"},  # the rollout with its scores; the data's one-step metrics
    ),
}


@pytest.fixture(scope="module")
def pair(small_data):
    from phctl.cli import main

    d, store = small_data["dir"], small_data["store"]
    args = ["compose", "m1", "m2", "--coupling", str(d / "C.npy"), "--name", "pair", "--store", str(store)]
    assert main(args) == 0
    return small_data


@pytest.mark.slow
@pytest.mark.parametrize("command", COMMANDS)
def test_a_cold_command_compiles_at_most_four_programs(pair, tmp_path, command):
    args, expected = COMMANDS[command]
    store = pair["store"]
    if command.startswith("train"):
        store = tmp_path / "store"  # a new model: nothing of the shared store is touched
    p = run_script("count_compiles.py", *args(pair["dir"], store), env=cold())
    result = last_json(p)
    assert result["code"] == 0, p.stderr[-2000:]
    names = {name.removeprefix("jit(").removesuffix(")") for name in result["programs"]}
    assert expected <= names, result["programs"]
    ours = [p for p in result["programs"] if p.removeprefix("jit(").removesuffix(")") not in LIBRARY_CONSTANTS]
    assert len(ours) <= 4, result["programs"]
    assert len(result["programs"]) <= 4, result["programs"]


# A linkage on its angles alone: the model's initialisation, the linkage start's (the simulation
# refinement's residuals, the distillation's features, the encoder's inputs, the check of its
# residual against the prepared model's), the training block, and the window error of the
# stored figures (the check against the start and the figure, on the same windows: one program).
LINKAGE_PROGRAMS = {
    "_init_program",
    "<lambda>",
    "_features",
    "_encoder_features",
    "_residuals",
    "_block",
    "window_error",
}


@pytest.mark.slow  # a cold process of a configuration mass's programs: about 40 s
def test_the_linkage_start_compiles_whole_programs_not_eager_operations(tmp_path):
    """``train --velocities --mass configuration --hidden 2`` on a driven arm's angles: each
    program is one of the start's or training's own, compiled once, none an operation run
    eagerly (18 programs before: 10 of them a cast, a reshape or a concatenation of the host's
    arrays, and the window error twice, on windows of two shapes)."""
    from helpers.reference_systems import write_h5
    from helpers.two_link import Arm, recording

    x, u, _ = recording(Arm(), 4, 100, 0.01, seed=0)
    data = write_h5(tmp_path / "angles.h5", x[..., :2], u, 0.01)
    argv = ["train", "--data", data, "--velocities", "--mass", "configuration", "--periodic", "0,1", "--hidden", "2",
            "--horizon", "16", "--hidden-samples", "8", "--steps", "2", "--store", tmp_path / "st", "-q"]  # fmt: skip
    p = run_script("count_compiles.py", *argv, env=cold())
    result = last_json(p)
    assert result["code"] == 0, p.stderr[-2000:]
    names = [name.removeprefix("jit(").removesuffix(")").split("__")[0] for name in result["programs"]]
    assert set(names) == LINKAGE_PROGRAMS, result["programs"]
    assert len(names) == len(LINKAGE_PROGRAMS), result["programs"]


@pytest.mark.parametrize("schedule", ["constant", "cosine"])
@pytest.mark.parametrize("stacked", [False, True])
def test_the_optimisers_first_state_is_optaxs_init_without_a_program(schedule, stacked):
    """The first training state's optimiser state (_optimiser_init fills its shapes with zeros on
    the host) is optax's own init, leaf for leaf (values, shapes and dtypes), for one model and
    for a stack of members."""
    from phctl.models import PHNN, PHNNConfig
    from phctl.training import TrainOptions, initial_ensemble_state, initial_state

    model = PHNN(PHNNConfig(2, 1), key=jax.random.PRNGKey(0))
    options = TrainOptions(steps=100, learning_rate=1e-3, schedule=schedule)
    state = initial_ensemble_state([model, model], options) if stacked else initial_state(model, options)
    init = options.optimiser().init
    params: Any = state.params  # the trainable leaves (typed as the model they partition)
    expected = jax.vmap(init)(params) if stacked else init(params)
    got = state.opt_state
    assert jax.tree_util.tree_structure(got) == jax.tree_util.tree_structure(expected)
    for a, b in zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(expected)):
        assert a.shape == b.shape
        assert a.dtype == b.dtype
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("x64", [False, True])
def test_a_program_compiled_ahead_is_not_compiled_again_by_its_call(x64):
    """compile_ahead compiles on a worker thread, under the caller's precision (JAX's x64 switch
    is thread-local): the call that follows finds it compiled, and computes what a plain call does."""
    import logging

    from phctl._runtime.ahead import compile_ahead

    compiled: list[str] = []

    class Log(logging.Handler):
        def emit(self, record):
            if record.getMessage().startswith("Finished XLA compilation of jit(ahead_program)"):
                compiled.append(record.getMessage())

    @eqx.filter_jit
    def ahead_program(model, x):
        return jax.numpy.tanh(model[0] * x) + model[1]

    handler, logged = Log(), jax.config.jax_log_compiles  # pyright: ignore[reportAttributeAccessIssue]
    logging.getLogger("jax").addHandler(handler)
    jax.config.update("jax_log_compiles", True)  # for every thread (the context manager is this thread's)
    try:
        with jax.enable_x64(x64):
            dtype = np.float64 if x64 else np.float32
            model, x = (np.full(3, 2.0, dtype), np.ones(3, dtype)), np.linspace(0, 1, 3).astype(dtype)
            compile_ahead(ahead_program, model, x).wait()
            assert len(compiled) == 1
            out = ahead_program(model, x)
            assert len(compiled) == 1, compiled
            assert out.dtype == dtype
            np.testing.assert_array_equal(out, np.tanh(model[0] * x) + model[1])
    finally:
        jax.config.update("jax_log_compiles", logged)
        logging.getLogger("jax").removeHandler(handler)

"""Control: damping injection never raises the model's energy (exactly, in float64), MPC's inputs
meet their bound exactly and its plans improve on their start, closed loops reach their targets
on plants phctl simulates, and `phctl control` writes what simulate writes and refuses bad input."""

from __future__ import annotations

import json

import h5py
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers.h5 import text
from helpers.models import make_model

from phctl.control import (
    Objective,
    StageCost,
    closed_loop,
    damping_controller,
    damping_input,
    energies,
    mpc_controller,
    mpc_step,
)
from phctl.simulation import to_float64
from phctl.systems import parse_subsystem

PLANT = "spring-mass-damper:m=1,k=1.5,b=0.3,law=linear"


def test_damping_injection_takes_power_out_of_the_model_at_every_state(x64):
    model = to_float64(make_model(3))
    x = np.random.default_rng(0).normal(size=(200, 2)) * 2
    for gain, u_max in ((0.5, None), (4.0, 0.2)):
        u = jax.vmap(lambda xi, g=gain, b=u_max: damping_input(model, xi, g, b))(x)
        y = jax.vmap(model.output)(x)
        assert np.all(np.sum(np.asarray(u) * np.asarray(y), axis=-1) <= 0)  # y^T u <= 0, clipped or not
        grad = jax.vmap(model.grad_hamiltonian)(x)
        power = jnp.sum(grad * jax.vmap(model.vector_field)(x, u), axis=-1)  # dH/dt along the model
        assert np.all(np.asarray(power) <= 1e-12)
        if u_max is not None:
            assert np.max(np.abs(np.asarray(u))) <= u_max


def test_the_learned_energy_falls_along_its_own_damped_closed_loop(x64):
    model = to_float64(make_model(1))
    objective = Objective(np.zeros(2), np.zeros(2))
    x0 = np.random.default_rng(1).normal(size=(8, 2))
    damped = closed_loop(model, damping_controller(model, 2.0, objective, 1), x0, 200, 0.01)
    free = closed_loop(model, lambda x, t: np.zeros((len(x), 1)), x0, 200, 0.01)
    h, h_free = energies(model, damped.states), energies(model, free.states)
    assert np.max(np.diff(h, axis=1)) <= 1e-10 * np.max(np.abs(h))  # RK4 of a dissipative flow: it falls
    assert np.all(h[:, -1] <= h_free[:, -1] + 1e-12)  # and damping takes out at least what R does


@pytest.mark.slow
def test_mpc_inputs_meet_the_bound_exactly_and_plans_improve(x64):
    plant = to_float64(parse_subsystem(PLANT))
    stage = StageCost.of(Objective(np.array([0.8, 0.0]), np.array([1.0, 0.1]), 1e-3, 0.3), np.float64, 1)
    x = jnp.asarray(np.random.default_rng(2).normal(size=(5, 2)))
    start = jnp.asarray(np.random.default_rng(3).normal(size=(5, 25, 1)) * 3)  # far beyond the bound in tanh
    for optimiser in ("adam", "lbfgs"):
        u, plan, cost = mpc_step(plant, x, start, 0.05, stage, 6, optimiser)
        assert np.max(np.abs(np.asarray(u))) <= 0.3
        assert np.max(np.abs(np.asarray(stage.bounded(plan)))) <= 0.3
        before = jax.vmap(lambda xi, vi: stage(plant, xi, vi, 0.05))(x, start)
        assert np.all(np.asarray(cost) < np.asarray(before))


def test_mpc_through_the_plant_holds_a_set_point_it_must_push_against(x64):
    plant = parse_subsystem(PLANT)
    objective = Objective(np.array([0.5, 0.0]), np.array([1.0, 0.0]), 1e-4, 2.0)
    loop = closed_loop(
        plant, mpc_controller(to_float64(plant), objective, 0.05, 20, 20, 1), np.zeros((1, 2)), 120, 0.05
    )
    held = loop.states[0, -20:, 0]  # the last second
    assert np.max(np.abs(held - 0.5)) < 0.02
    assert loop.inputs[0, -1, 0] > 0.5  # the spring pulls back: the input must push to hold it
    assert np.max(np.abs(loop.inputs)) <= 2.0


# ---- the command line -------------------------------------------------------------------------


def test_control_cli_writes_the_closed_loop_as_simulate_writes_data(cli, tmp_path):
    out = tmp_path / "closed.h5"
    args = ("control", "--oracle", "-s", PLANT, "--target", "0=0.5", "--u-max", "2", "--steps", "80")
    code, stdout, err = cli(*args, "--x0", "0,0", "--dt", "0.05", "--horizon", "20", "--json", "--out", out)
    assert code == 0, err
    metrics = json.loads(stdout)
    assert metrics["oracle"] is True
    assert metrics["bound_violations"] == 0
    assert metrics["final_error"] < 0.02
    assert metrics["step_seconds"] > 0
    from phctl.io.hdf5 import read_trajectories

    traj = read_trajectories(out)
    assert traj.controls is not None
    assert traj.states.shape == (1, 81, 2)
    assert traj.controls.shape == (1, 80, 1)
    assert traj.dt == 0.05
    with h5py.File(out) as f:
        assert json.loads(text(f, "system"))["kind"] == "spring-mass-damper"
    # The closed loop replays: the written inputs through the plant give the written states.
    from phctl.simulation import simulate_system

    replay = simulate_system(parse_subsystem(PLANT), traj.states[:, 0], traj.controls, traj.dt)
    np.testing.assert_allclose(replay.states, traj.states, rtol=0, atol=1e-12)


@pytest.mark.slow
def test_control_through_a_learned_model_and_damping(cli, small_data, tmp_path):
    from helpers import S2

    store = small_data["store"]
    common = ("control", "m2", "-s", S2, "--store", store, "--x0", "0.5,0.5", "--steps", "40", "--json")
    code, out, err = cli(*common, "--target", "*=0", "--horizon", "10")
    assert code == 0, err
    mpc = json.loads(out)
    assert mpc["plant_energy_end"] < mpc["plant_energy_start"]
    # An ensemble plans through its members' mean vector field.
    code, _, err = cli("train", "--data", small_data["dir"] / "s2.h5", "--steps", "30", "--seeds", "0-1",
                       "--name", "ens2", "--store", tmp_path / "own", "-q")  # fmt: skip
    assert code == 0, err
    own = ("control", "ens2", "-s", S2, "--store", tmp_path / "own", "--x0", "0.5,0.5", "--steps", "30", "--json")
    for extra in (("--horizon", "5"), ("--controller", "damping", "--gain", "2")):
        code, out, err = cli(*own, "--target", "*=0", *extra)
        assert code == 0, err
        run = json.loads(out)
        assert np.isfinite(run["cost"])
        if "damping" in extra:
            assert run["plant_energy_end"] < run["plant_energy_start"]


@pytest.mark.parametrize(
    ("args", "code", "message"),
    [
        (("--oracle", "-s", PLANT), 2, "give a --target"),
        (("--oracle", "-s", PLANT, "--target", "speed=1"), 2, "names no coordinate"),
        (("--oracle", "-s", PLANT, "--target", "0=x"), 2, "COORD=VALUE"),
        (("m1", "--oracle", "-s", PLANT, "--target", "0=1"), 2, "not both"),
        (("--oracle", "-s", PLANT, "--target", "0=1", "--x0", "0,0,0"), 2, "--x0 has 3 values"),
        (("--oracle", "-s", PLANT, "--target", "0=1", "--u-max", "-1"), 2, "--u-max"),
        (("--oracle", "-s", PLANT, "--target", "0=1", "--drive", "motor.voltage"), 2, "names no input"),
        (("--oracle", "-s", PLANT, "--target", "0=1", "--horizon", "0"), 2, "--horizon"),
        (("--oracle", "-s", PLANT, "--target", "0=1", "--controller", "damping", "--gain", "-1"), 2, "--gain"),
        (("--oracle", "-s", PLANT, "--target", "0=1", "--u-max", "0"), 2, "--u-max"),
        (("m1", "-s", PLANT, "-s", PLANT, "--coupling", "C.npy", "--target", "0=1"), 3, "dimension"),
    ],
)
def test_control_refuses_bad_input_in_one_line_and_writes_nothing(cli, small_data, tmp_path, args, code, message):
    args = tuple(str(small_data["dir"] / a) if a == "C.npy" else a for a in args)
    out = tmp_path / "closed.h5"
    got, _, err = cli("control", *args, "--store", small_data["store"], "--out", out, "--steps", "5")
    assert got == code, err
    assert message in err
    assert len(err.strip().splitlines()) == 1
    assert not out.exists()

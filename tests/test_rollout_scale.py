"""evaluate as three programs (one in a second thread) against the one program it replaced;
loading a composite without compiling; a 1,000-part system file of named parts end to end."""

import logging

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import ROOT, cli_power_rounding, load_module

from phctl.integrate import rk4_rollout
from phctl.metrics import (
    _chunked,
    evaluate,
    flat_transitions,
    identity_one_step_error,
    one_step_predictions,
    one_step_share,
    rollout_share,
)
from phctl.metrics import rollout_error as rollout_error_of
from phctl.models import PHNN, PHNNConfig
from phctl.systems import Composite, assemble, parse_subsystem
from phctl.systems.composite import _same_model, group_indices
from phctl.systems.coupling_matrix import block_offsets


@eqx.filter_jit
def one_program(model, states, controls, dt):
    """evaluate's metrics as the single compiled program of phctl 0.x computed them (and the two
    shares added since)."""
    predicted = jax.vmap(lambda x, u: rk4_rollout(model.vector_field, x, u, dt))(states[:, 0], controls)
    x, u, xn = flat_transitions(states, controls)
    px, pu, _ = flat_transitions(predicted, controls)
    pred = one_step_predictions(model, x, u, dt)
    metrics = {
        "one_step_error": jnp.mean(jnp.linalg.norm(pred - xn, axis=-1)),
        "one_step_share": one_step_share(pred, x, xn),
        "identity_one_step_error": identity_one_step_error(states),
        "rollout_error": rollout_error_of(predicted, states),
        "rollout_share": rollout_share(predicted, states),
        "mean_state_norm": jnp.mean(jnp.linalg.norm(states[:, 1:], axis=-1)),
        "max_power_violation": jnp.max(_chunked(model.power_violation, px, pu)),
    }
    return metrics, predicted


def mixed_composite():
    """Two learned masses, a known spring between them, a known pendulum: three kinds, four groups."""
    keys = jax.random.split(jax.random.PRNGKey(0), 2)
    a = PHNN(PHNNConfig(2, 1, input="mlp"), key=keys[0])
    b = PHNN(PHNNConfig(2, 1), key=keys[1])
    spring, arm = parse_subsystem("spring:k=2"), parse_subsystem("pendulum:m=0.3,l=0.5,b=0.02")
    subs = [a, spring, b, spring, a, arm]
    dims = [s.state_dim for s in subs]
    n = sum(dims)
    o = block_offsets(tuple(dims))
    C = np.zeros((n, n))
    for s in (1, 3):  # each spring twists at the velocity of the mass before it, minus the next one's
        C[o[s], o[s - 1] + 1], C[o[s], o[s + 1] + 1] = 1.0, -1.0
    return assemble(subs, C - C.T)


@pytest.mark.slow  # 26 s of compiling; tests/test_measurements.py checks the metrics' thread computes in float64
@pytest.mark.parametrize("wide", [False, True], ids=["float32", "float64"])
def test_evaluate_gives_the_bits_of_one_program(wide):
    with jax.enable_x64(wide):  # the metrics' thread must compute in the caller's precision
        model = mixed_composite()
        dtype = np.float64 if wide else np.float32
        rng = np.random.default_rng(1)
        states = rng.normal(size=(3, 41, model.state_dim)).astype(dtype)
        controls = rng.normal(size=(3, 40, model.control_dim)).astype(dtype)
        metrics, predicted = evaluate(model, states, controls, 0.01)
        reference, expected = one_program(model, jnp.asarray(states), jnp.asarray(controls), jnp.asarray(0.01, dtype))
        assert predicted.dtype == dtype
        np.testing.assert_array_equal(np.asarray(predicted), np.asarray(expected))
        assert list(metrics) == sorted(reference)  # all of them, in the order rollout --json prints them in
        expected_metrics = {k: float(v) for k, v in sorted(reference.items())}
        # The power violation comes from each step's first stage now, a different program
        # than the one over the predicted states: the same values up to rounding.
        power, expected_power = metrics.pop("max_power_violation"), expected_metrics.pop("max_power_violation")
        assert metrics == expected_metrics
        assert power == pytest.approx(expected_power, rel=1e-12 if wide else 2e-4)
        assert power < 0  # a dissipative model: dH/dt - y u = -h R h


def test_group_indices_are_each_members_coordinates():
    model = mixed_composite()
    o, co = block_offsets(model.state_dims), block_offsets(model.control_dims)
    for j, (m, sidx, cidx) in enumerate(model._groups()):
        members = [i for i, a in enumerate(model.assignment) if a == j]
        assert m is model.models[j]
        np.testing.assert_array_equal(sidx, [np.arange(o[i], o[i + 1]) for i in members])
        np.testing.assert_array_equal(cidx, np.reshape([np.arange(co[i], co[i + 1]) for i in members], cidx.shape))
        assert sidx.dtype == cidx.dtype == np.int32
    hits = group_indices.cache_info().hits
    model._groups()
    assert group_indices.cache_info().hits == hits + 1  # asked again, not rebuilt


def test_grouped_vector_field_equals_the_unrolled_one_in_float64(x64):
    model = mixed_composite()
    assert len(model.models) == 4  # a, spring, b, arm: equal subsystems share one vmapped call
    rng = np.random.default_rng(2)
    x, u = jnp.asarray(rng.normal(size=model.state_dim)), jnp.asarray(rng.normal(size=model.control_dim))
    so, co = block_offsets(model.state_dims), block_offsets(model.control_dims)

    @eqx.filter_jit  # one program each, not an eager program per operation
    def unrolled(model, x, u):
        h = jnp.concatenate([s.grad_hamiltonian(x[so[i] : so[i + 1]]) for i, s in enumerate(model.subsystems)])
        f = [
            s.vector_field_from_grad(x[so[i] : so[i + 1]], h[so[i] : so[i + 1]], u[co[i] : co[i + 1]])
            for i, s in enumerate(model.subsystems)
        ]
        return h, jnp.concatenate(f)

    @eqx.filter_jit
    def grouped(model, x, h, u):
        return model.grad_hamiltonian(x), model.uncoupled_vector_field_from_grad(x, h, u), model.vector_field(x, u)

    h, f = unrolled(model, x, u)
    gh, gf, vf = grouped(model, x, h, u)
    np.testing.assert_allclose(gh, h, rtol=1e-14, atol=1e-14)
    np.testing.assert_allclose(gf, f, rtol=1e-14, atol=1e-14)
    np.testing.assert_allclose(vf, f + np.asarray(model.coupling) @ np.asarray(h), rtol=1e-13, atol=1e-13)


def test_same_model_compares_values_on_the_host():
    a = PHNN(PHNNConfig(2, 1), key=jax.random.PRNGKey(0))
    copy = jax.tree_util.tree_map(lambda v: jnp.array(v, copy=True) if isinstance(v, jax.Array) else v, a)
    other = eqx.tree_at(lambda m: m.J, a, a.J * 2)
    assert copy is not a
    assert _same_model(a, copy)
    assert not _same_model(a, other)
    assert not _same_model(a, PHNN(PHNNConfig(2, 1, width=16), key=jax.random.PRNGKey(0)))
    assert _same_model(parse_subsystem("spring:k=2"), parse_subsystem("spring:k=2"))
    assert not _same_model(parse_subsystem("spring:k=2"), parse_subsystem("spring:k=3"))
    assert len(Composite([a, copy, other], np.zeros((6, 6))).models) == 2
    traced = eqx.filter_jit(lambda m: jnp.asarray(_same_model(m, a)))(a)  # traced leaves: distinct
    assert not bool(traced)


def test_loading_a_composite_compiles_nothing(cli, small_data, caplog):
    from phctl.io.models import load_models
    from phctl.io.store import open_store

    store = small_data["store"]
    assert cli("chain-coupling", "10", small_data["dir"] / "C10.npy")[0] == 0
    code, out, err = cli("compose", *["m1"] * 9, "m2", "--coupling", small_data["dir"] / "C10.npy", "--store", store)
    assert code == 0, err
    digest = out.split()[-1]
    with jax.log_compiles(True), caplog.at_level(logging.WARNING):
        caplog.clear()
        (_,), (model,) = load_models(open_store(store), [digest])
        compiled = [r.getMessage() for r in caplog.records if "Compiling" in r.getMessage()]
        jnp.asarray(np.zeros(4817))  # a shape nothing else lifts: this does compile, and is seen
        seen = [r.getMessage() for r in caplog.records if "Compiling" in r.getMessage()]
    assert compiled == []
    assert len(seen) == 1
    assert len(model.models) == 2


@pytest.mark.slow
def test_a_thousand_named_parts_compose_and_roll_out(cli, tmp_path):
    """A mixed file of 1,000 parts (learned Duffing and linear masses, known springs) end to end."""
    import json

    rollout_scale = load_module(ROOT / "benchmarks" / "rollout_scale.py")
    DUFFING, LINEAR, mixed_file = rollout_scale.DUFFING, rollout_scale.LINEAR, rollout_scale.mixed_file

    store = tmp_path / "store"
    for name, spec in (("duffing1", DUFFING), ("linear1", LINEAR)):
        assert cli("simulate", tmp_path / f"{name}.h5", "-s", spec, "--trajectories", "2", "--steps", "20")[0] == 0
        code, _, err = cli("train", "--data", tmp_path / f"{name}.h5", "--structure-of", spec, "--steps", "5",
                           "--name", name, "--store", store, "-q")  # fmt: skip
        assert code == 0, err
    mixed_file(tmp_path / "mixed.toml", 1000)
    code, _, err = cli("simulate", tmp_path / "mixed.h5", "--spec", tmp_path / "mixed.toml", "--trajectories", "2",
                       "--steps", "50", "--control", "sine", "--control-on", "1")  # fmt: skip
    assert code == 0, err
    code, out, err = cli("compose", "--spec", tmp_path / "mixed.toml", "--name", "mixed", "--store", store)
    assert code == 0, err
    assert "into a 1500-dimensional model" in err
    code, out, err = cli("rollout", "mixed", "--data", tmp_path / "mixed.h5", "--json", "--store", store)
    assert code == 0, err
    result = json.loads(out.strip().splitlines()[-1])
    assert len(result["coordinates"]) == 1500
    assert result["coordinates"][:3] == ["d0.dq", "d0.p", "s0.dq"]
    assert np.isfinite(result["one_step_error"])
    # Passive by construction, known parts included: zero up to the rounding of n + m <= 2n products.
    assert result["max_power_violation"] <= cli_power_rounding(result, terms=2 * len(result["coordinates"]))

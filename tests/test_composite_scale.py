"""The grouped, sparse composite against dense block matrices; sparse files and system files."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import power_rounding, power_violation

from phctl.errors import InvalidInputError
from phctl.io.hdf5 import read_trajectories
from phctl.models import PHNN, PHNNConfig
from phctl.systems import Composite, SparseCoupling, assemble, chain_coupling, check_coupling


def dense_vector_field(comp, x, u):
    """(J_c - R_c) grad H + G_c u from the dense block-diagonal matrices."""
    h = jnp.concatenate([s.grad_hamiltonian(xi) for s, xi in zip(comp.subsystems, comp._split(x, comp.state_dims))])
    return (comp.structure(x) - comp.dissipation(x)) @ h + comp.input_matrix(x) @ u


@pytest.mark.slow  # 25 s; test_large_chain_float32_matches_dense_to_1e6 compares grouped and dense at scale
def test_grouped_sparse_composite_equals_dense(x64):
    keys = jax.random.split(jax.random.PRNGKey(0), 3)
    models = [
        PHNN(PHNNConfig(2, 1, input="mlp"), key=keys[0]),
        PHNN(PHNNConfig(2, 1), key=keys[1]),
        PHNN(PHNNConfig(4, 2, input="mlp"), key=keys[2]),
    ]
    order = [0, 1, 0, 2, 0, 0, 1, 2, 0, 1]
    subs = [models[i] for i in order]
    dims = [s.state_dim for s in subs]
    rng = np.random.default_rng(1)
    n = sum(dims)
    A = rng.normal(size=(n, n)) * (rng.uniform(size=(n, n)) < 0.2)
    C = A - A.T
    o = np.concatenate([[0], np.cumsum(dims)])
    for i in range(len(dims)):
        C[o[i] : o[i + 1], o[i] : o[i + 1]] = 0
    comp = assemble(subs, C)
    assert len(comp.models) == 3
    assert comp.assignment == tuple(order)
    assert np.array_equal(np.asarray(comp.coupling), C)
    for _ in range(5):
        x, u = jnp.asarray(rng.normal(size=n)), jnp.asarray(rng.normal(size=comp.control_dim))
        np.testing.assert_allclose(comp.vector_field(x, u), dense_vector_field(comp, x, u), rtol=1e-12, atol=1e-12)
        assert power_violation(comp, x, u) <= power_rounding(comp, x, u)  # -h R h <= 0, up to rounding


@pytest.mark.slow
def test_large_chain_float32_matches_dense_to_1e6():
    a, b = PHNN(PHNNConfig(2, 1), key=jax.random.PRNGKey(3)), PHNN(PHNNConfig(2, 1), key=jax.random.PRNGKey(4))
    k = 40
    sparse = Composite([a] * (k - 1) + [b], chain_coupling(k, sparse=True))
    dense = Composite([a] * (k - 1) + [b], chain_coupling(k))
    x = jnp.asarray(np.random.default_rng(2).normal(size=2 * k), jnp.float32)
    u = jnp.ones(k, jnp.float32)
    assert len(sparse.models) == 2
    # Compiled, not eager: 40 subsystems of eager operations compile hundreds of tiny programs.
    grouped = eqx.filter_jit(lambda m, x, u: m.vector_field(x, u))(sparse, x, u)
    np.testing.assert_allclose(grouped, eqx.filter_jit(dense_vector_field)(dense, x, u), atol=1e-6)


def test_sparse_checks():
    sc = chain_coupling(3, sparse=True)
    check_coupling(sc, (2, 2, 2))
    bad = SparseCoupling((6, 6), np.array([1]), np.array([2]), np.array([1.0]))
    with pytest.raises(InvalidInputError, match="skew"):
        check_coupling(bad, (2, 2, 2))
    inside = SparseCoupling.from_upper((6, 6), [0], [1], np.array([1.0]))
    with pytest.raises(InvalidInputError, match="diagonal block 1"):
        check_coupling(SparseCoupling(inside.shape, inside.rows, inside.cols, np.asarray(inside.vals)), (2, 2, 2))


@pytest.mark.slow
def test_spec_file_and_sparse_npz_through_cli(cli, small_data, tmp_path):
    spec = tmp_path / "chain.toml"
    spec.write_text(
        'coupling = "chain"\n'
        '[[subsystem]]\nspec = "spring-mass-damper:m=1,k=1.2,b=1.7"\nmodel = "m1"\ncount = 29\n'
        '[[subsystem]]\nspec = "spring-mass-damper:m=1,k=1.5,b=1.7"\nmodel = "m2"\n'
    )
    store = small_data["store"]
    code, _, err = cli(
        "simulate",
        tmp_path / "chain.h5",
        "--spec",
        spec,
        "--trajectories",
        "2",
        "--steps",
        "30",
        "--control",
        "sine",
        "--control-on",
        "30",
    )
    assert code == 0, err
    data = read_trajectories(tmp_path / "chain.h5")
    assert data.states.shape == (2, 31, 60)
    assert data.meta["system"]["assignment"] == [0] * 29 + [1]
    code, out, err = cli("compose", "--spec", spec, "--store", store, "--data", tmp_path / "chain.h5")
    assert code == 0, err
    assert "never saw" not in err  # only subsystem 30 (m2, trained on forced data) is driven here
    via_spec = out.split()[-1]
    assert cli("chain-coupling", "30", tmp_path / "C.npz")[0] == 0
    code, out, _ = cli("compose", *["m1"] * 29, "m2", "--coupling", tmp_path / "C.npz", "--store", store)
    assert code == 0
    assert out.split()[-1] == via_spec
    code, out, err = cli("rollout", via_spec, "--data", tmp_path / "chain.h5", "--json", "--store", store)
    assert code == 0, err
    for text, message in (
        ('coupling = "chain"\n', "[[subsystem]]"),
        ('[[subsystem]]\nmodel = "m1"\ncount = 0\n', "count"),
        ("not = [toml", "TOML"),
    ):
        spec.write_text(text)
        code, _, err = cli("compose", "--spec", spec, "--store", store)
        assert code == 3
        assert message in err
    code, _, err = cli("compose", "m1", "--spec", spec, "--store", store)
    assert code == 2
    assert "not both" in err
    scipy = pytest.importorskip("scipy.sparse")  # jax depends on scipy; files it writes must load
    M = scipy.load_npz(tmp_path / "C.npz").toarray()
    assert np.array_equal(M, chain_coupling(30))
    scipy.save_npz(tmp_path / "csr.npz", scipy.csr_matrix(M))
    code, out, _ = cli("compose", *["m1"] * 29, "m2", "--coupling", tmp_path / "csr.npz", "--store", store)
    assert code == 0
    assert out.split()[-1] == via_spec

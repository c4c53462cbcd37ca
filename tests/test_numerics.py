"""Exact identities of the port-Hamiltonian numerics, in float64."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from phctl.coupling import chain_mask, estimate_coupling, fit_coupling_lstsq, free_entries, min_transitions
from phctl.errors import InvalidInputError, UsageError
from phctl.integrate import rk4_rollout
from phctl.metrics import predict_trajectories
from phctl.models import PHNN, PHNNConfig, canonical_structure, trainable_filter
from phctl.systems import Composite, SpringMassDamper, assemble, chain_coupling, check_coupling

pytestmark = pytest.mark.usefixtures("x64")


def random_coupling(rng, dims):
    n = sum(dims)
    A = rng.normal(size=(n, n))
    C = A - A.T
    o = np.concatenate([[0], np.cumsum(dims)])
    for i in range(len(dims)):
        C[o[i] : o[i + 1], o[i] : o[i + 1]] = 0
    return C


def random_phnn(seed, n=2, m=1, **kw):
    return PHNN(PHNNConfig(n, m, **kw), key=jax.random.PRNGKey(seed))


def perturb(model, seed):
    """Random, non-zero values in every trainable parameter (G starts at zero otherwise; J stays)."""
    params, static = eqx.partition(model, trainable_filter(model))
    leaves, treedef = jax.tree_util.tree_flatten(params)
    keys = jax.random.split(jax.random.PRNGKey(seed), len(leaves))
    new = [leaf + 0.5 * jax.random.normal(k, leaf.shape, leaf.dtype) for leaf, k in zip(leaves, keys)]
    return eqx.combine(jax.tree_util.tree_unflatten(treedef, new), static)


@eqx.filter_jit  # one program for every seed and state (op by op, the first seed took 8.1 s; jitted 6.4 s)
def _structure_and_dissipation(comp, x):
    return comp.structure(x), comp.dissipation(x)


@pytest.mark.parametrize("seed", range(5))
def test_composite_structure_is_skew_and_dissipation_psd(seed):
    rng = np.random.default_rng(seed)
    dims = (2, 4, 2)
    subs = [
        perturb(random_phnn(seed * 10 + i, n, 1, dissipation=d), seed + i)
        for i, (n, d) in enumerate(zip(dims, ("mlp", "constant", "mlp")))
    ]
    comp = assemble(subs, random_coupling(rng, dims))
    for x in rng.normal(size=(10, sum(dims))):
        J, R = (np.asarray(a) for a in _structure_and_dissipation(comp, jnp.asarray(x)))
        assert np.array_equal(J, -J.T)
        assert np.array_equal(R, R.T)
        assert np.linalg.eigvalsh(R).min() >= -1e-12 * max(1, np.abs(R).max())


@pytest.mark.parametrize("kind", ["mlp", "constant"])
def test_learned_dissipation_is_psd(kind):
    rng = np.random.default_rng(1)
    for seed in range(5):
        model = perturb(random_phnn(seed, 4, 2, dissipation=kind), seed)
        for x in rng.normal(size=(20, 4)):
            R = np.asarray(model.dissipation(jnp.asarray(x)))
            L = np.asarray(model.cholesky_factor(jnp.asarray(x)))
            assert np.array_equal(L, np.tril(L))
            assert np.all(np.diag(L) >= 0)
            assert np.linalg.eigvalsh(R).min() >= -1e-12 * max(1, np.abs(R).max())


@eqx.filter_jit  # one program per model structure for every seed (op by op: 6.5 s of the test)
def _power_and_gradient(model, x, u):
    return jax.vmap(model.power_violation)(x, u), jax.vmap(model.grad_hamiltonian)(x)


@pytest.mark.parametrize("input_kind", ["constant", "mlp"])
def test_phnn_is_passive(input_kind):
    """dH/dt <= y^T u for random PHNNs (and composites of them), states and inputs."""
    rng = np.random.default_rng(2)
    for seed in range(5):
        a = perturb(random_phnn(seed, 2, 1, input=input_kind), seed)
        b = perturb(random_phnn(seed + 50, 2, 1, input=input_kind), seed + 1)
        comp = assemble([a, b], random_coupling(rng, (2, 2)))
        for model, n, m in ((a, 2, 1), (comp, 4, 2)):
            x = jnp.asarray(rng.normal(size=(50, n)) * 2)
            u = jnp.asarray(rng.normal(size=(50, m)) * 3)
            v, h = (np.asarray(a) for a in _power_and_gradient(model, x, u))
            scale = np.max(np.abs(h)) ** 2 + 1
            assert v.max() <= 1e-12 * scale  # float64: about 4,500 ulps of the products h f and y u it sums


def test_g_starts_at_zero_and_j_is_canonical():
    model = random_phnn(0, 4, 2)
    assert np.array_equal(np.asarray(model.input_matrix(jnp.zeros(4))), np.zeros((4, 2)))
    J = canonical_structure(4)
    assert np.array_equal(J, [[0, 0, 1, 0], [0, 0, 0, 1], [-1, 0, 0, 0], [0, -1, 0, 0]])
    Ji = canonical_structure(4, interleaved=True)
    assert np.array_equal(Ji, [[0, 1, 0, 0], [-1, 0, 0, 0], [0, 0, 0, 1], [0, 0, -1, 0]])
    assert np.array_equal(canonical_structure(2), [[0, 1], [-1, 0]])
    with pytest.raises(InvalidInputError):
        PHNNConfig(3, 1)


def test_rk4_is_fourth_order_on_linear_oscillator():
    w = 2.0
    f = lambda x, u: jnp.array([x[1], -(w**2) * x[0]])  # noqa: E731
    x0 = jnp.array([1.0, 0.0])
    t_end = 2.0
    exact = np.array([np.cos(w * t_end), -w * np.sin(w * t_end)])
    errors, dts = [], [0.1, 0.05, 0.025, 0.0125]
    for dt in dts:
        steps = int(round(t_end / dt))
        xs = rk4_rollout(f, x0, jnp.zeros((steps, 0)), dt)
        errors.append(np.linalg.norm(np.asarray(xs[-1]) - exact))
    slope = np.polyfit(np.log(dts), np.log(errors), 1)[0]
    assert 3.8 < slope < 4.2


def paper_composite_vector_field(x, u, p1, p2):
    """Appendix B, written out by hand: J_c, R_c, G_c of the two coupled spring-mass-dampers."""
    (m1, k1, b1), (m2, k2, b2) = p1, p2
    dq1, pp1, dq2, pp2 = x
    grad = np.array([k1 * dq1, pp1 / m1, k2 * dq2, pp2 / m2])
    J = np.array([[0, 1, 0, 0], [-1, 0, 1, 0], [0, -1, 0, 1], [0, 0, -1, 0]], float)
    R = np.diag([0, b1 * pp1**2 / m1**2, 0, b2 * pp2**2 / m2**2])
    G = np.array([[0, 0], [1, 0], [0, 0], [0, 1]], float)
    return (J - R) @ grad + G @ u


def test_true_composition_reproduces_true_composite():
    p1, p2 = (1.0, 1.2, 1.7), (1.3, 1.5, 0.9)
    subs = [SpringMassDamper.from_params(dict(zip("mkb", p))) for p in (p1, p2)]
    comp = assemble(subs, chain_coupling(2))
    rng = np.random.default_rng(3)
    for _ in range(20):
        x, u = rng.uniform(-2, 2, 4), rng.uniform(-1, 1, 2)
        got = np.asarray(comp.vector_field(jnp.asarray(x), jnp.asarray(u)))
        assert np.max(np.abs(got - paper_composite_vector_field(x, u, p1, p2))) < 1e-10


def exact_subsystems():
    return [
        SpringMassDamper.from_params(dict(m=1, k=1.2, b=1.7)),
        SpringMassDamper.from_params(dict(m=1, k=1.5, b=1.7)),
    ]


def test_lstsq_recovers_c_from_exact_derivatives():
    subs = exact_subsystems()
    C = chain_coupling(2)
    comp = Composite(subs, C)
    rng = np.random.default_rng(4)
    dt = 0.01
    x, u = rng.uniform(-1, 1, (4, 4)), rng.uniform(-1, 1, (4, 2))
    f = np.asarray(jax.vmap(comp.vector_field)(jnp.asarray(x), jnp.asarray(u)))
    C_fit = fit_coupling_lstsq(subs, x, u, x + dt * f, dt)
    assert np.max(np.abs(C_fit - C)) < 1e-8
    assert np.array_equal(C_fit, -C_fit.T)


def test_lstsq_recovers_general_c_for_several_subsystems_of_mixed_dims():
    rng = np.random.default_rng(5)
    dims = (2, 4, 2)
    subs = [perturb(random_phnn(i, n, 1), i) for i, n in enumerate(dims)]
    C = random_coupling(rng, dims)
    comp = Composite(subs, C)
    N = min_transitions(dims) + 2
    x, u = rng.normal(size=(N, 8)), rng.normal(size=(N, 3))
    f = np.asarray(jax.vmap(comp.vector_field)(jnp.asarray(x), jnp.asarray(u)))
    C_fit = fit_coupling_lstsq(subs, x, u, x + 0.01 * f, 0.01)
    assert np.max(np.abs(C_fit - C)) < 1e-8


def test_rk4_fit_recovers_c_where_euler_cannot():
    subs = exact_subsystems()
    C = chain_coupling(2)
    rng = np.random.default_rng(6)
    dt = 0.01
    x0, us = rng.uniform(-1, 1, (4, 4)), rng.uniform(-1, 1, (4, 1, 2))
    xn = np.asarray(predict_trajectories(Composite(subs, C), jnp.asarray(x0), jnp.asarray(us), dt))[:, 1]
    u = us[:, 0]
    euler = estimate_coupling(subs, x0, u, xn, dt, method="euler")
    rk4 = estimate_coupling(subs, x0, u, xn, dt, method="rk4")
    assert np.max(np.abs(rk4 - C)) < 1e-10
    assert np.max(np.abs(euler - C)) > 1e-4


def test_too_few_transitions_is_refused_and_chain_mask_shrinks_unknowns():
    dims = (2,) * 10
    assert len(free_entries(dims)) == 180
    assert min_transitions(dims) == 9
    assert len(free_entries(dims, chain_mask(10))) == 36
    assert min_transitions(dims, chain_mask(10)) == 2
    subs = [exact_subsystems()[0]] * 10
    x = np.zeros((4, 20))
    with pytest.raises(UsageError, match="use transitions 9 or more"):
        fit_coupling_lstsq(subs, x, np.zeros((4, 10)), x, 0.01)


def test_chain_of_ten_recovered_with_mask():
    subs = [exact_subsystems()[0]] * 9 + [exact_subsystems()[1]]
    C = chain_coupling(10)
    comp = Composite(subs, C)
    rng = np.random.default_rng(7)
    x, u = rng.uniform(-1, 1, (4, 20)), rng.uniform(-1, 1, (4, 10))
    f = np.asarray(jax.vmap(comp.vector_field)(jnp.asarray(x), jnp.asarray(u)))
    C_fit = fit_coupling_lstsq(subs, x, u, x + 0.01 * f, 0.01, chain_mask(10))
    assert np.max(np.abs(C_fit - C)) < 1e-8


@pytest.mark.parametrize(
    ("C", "message"),
    [
        (np.zeros((3, 3)), "shape"),
        (np.array([[0, 0, 1, 0], [0, 0, 0, 0], [1, 0, 0, 0], [0, 0, 0, 0.0]]), "skew"),
        (np.array([[0, 1, 0, 0], [-1, 0, 0, 0], [0, 0, 0, 0], [0, 0, 0, 0.0]]), "diagonal block 1"),
        (np.full((4, 4), np.nan), "NaN"),
    ],
)
def test_bad_couplings_are_refused(C, message):
    with pytest.raises(InvalidInputError, match=message):
        check_coupling(C, (2, 2))

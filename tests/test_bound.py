"""Theorem 1 as a diagnostic: phctl.bound and `phctl bound`."""

import json

import h5py
import jax.numpy as jnp
import numpy as np
import pytest

from phctl.bound import combine_terms, composite_error_bound, pointwise_terms, sample_states
from phctl.errors import InvalidInputError
from phctl.io.hdf5 import read_trajectories
from phctl.io.models import load_model
from phctl.io.store import Store
from phctl.systems import Composite, SpringMassDamper, chain_coupling, system_from_description


def _learned_and_true(small_data):
    st = Store(small_data["store"])
    m1, m2 = (load_model(st, st.resolve(r)) for r in ("m1", "m2"))
    traj = read_trajectories(small_data["dir"] / "c.h5")
    true = system_from_description(traj.meta["system"])
    assert isinstance(true, Composite)  # c.h5 is the composite's data
    x, u = sample_states(traj.states, traj.controls_or_zeros(2))
    return Composite([m1, m2], small_data["C"]), true, x, u


@pytest.mark.slow
def test_measured_error_never_exceeds_the_bound(small_data):
    learned, true, x, u = _learned_and_true(small_data)
    p = pointwise_terms(true, learned, x, u)
    assert p["measured"].shape == (x.shape[0],)
    # At every state: ||P_c - P_c,theta|| <= sum_i eps_i(x) + sum_{i!=j} (gamma_ij(x) + sigma_ij(x) eta_j(x)).
    assert np.all(p["measured"] <= p["bound"] * (1 + 1e-12) + 1e-14)
    r = composite_error_bound(true, learned, x, u)
    assert r["num_states"] == x.shape[0] == 4 * 60
    assert 0 < r["measured_error"] <= r["pointwise_bound_max"] <= r["bound"]
    assert r["measured_error"] == pytest.approx(p["measured"].max())
    assert r["eps"] == pytest.approx(p["eps"].max(0).tolist())
    # The known C is used: no coupling error; sigma is the 2-norm of C's blocks (1 for the chain).
    assert np.allclose(r["gamma"], 0)
    assert np.allclose(r["sigma"], [[0, 1], [1, 0]])
    # The two forms, written out for k = 2.
    eps, eta, g, s = r["eps"], r["eta"], np.array(r["gamma"]), np.array(r["sigma"])
    assert r["bound"] == pytest.approx(eps[0] + eps[1] + g[0, 1] + s[0, 1] * eta[1] + g[1, 0] + s[1, 0] * eta[0])
    assert r["bound_paper_form"] == pytest.approx(eps[0] + eps[1] + 2 * (g[0, 1] + s[0, 1] * eta[1]))
    assert r["bound"] == pytest.approx(r["subsystem_term"] + r["coupling_term"] + r["gradient_term"])


def test_true_parts_and_true_c_give_zero(x64):
    rng = np.random.default_rng(0)
    subs = [SpringMassDamper(1.0, 1.2, 1.7), SpringMassDamper(1.0, 1.5, 1.7), SpringMassDamper(2.0, 0.5, 0.3)]
    C = chain_coupling(3)
    true, same = Composite(subs, C), Composite([SpringMassDamper(s.mass, s.stiffness, s.damping) for s in subs], C)
    x, u = rng.uniform(-1, 1, (200, 6)), rng.uniform(-1, 1, (200, 3))
    r = composite_error_bound(true, same, x, u)
    # The same parts computed the same way: every term is exactly 0, or float64 rounding of O(1) terms.
    for key in ("measured_error", "bound", "bound_paper_form", "pointwise_bound_max"):
        assert r[key] < 1e-12, key
    assert np.max(r["eps"]) < 1e-12
    assert np.max(r["eta"]) < 1e-12
    assert np.max(r["gamma"]) < 1e-12
    assert np.array(r["sigma"])[0, 1] == pytest.approx(1.0)


def test_paper_printed_form_is_not_a_bound(x64):
    # A wrong mass in submodel 1 only (no damping): the error in grad H_1 enters subsystem 2 through
    # C_21, a term (2, 1) that the printed form replaces by the (1, 2) term, which is zero here.
    true = Composite([SpringMassDamper(1.0, 1.2, 0.0), SpringMassDamper(1.0, 1.5, 0.0)], chain_coupling(2))
    model = Composite([SpringMassDamper(2.0, 1.2, 0.0), SpringMassDamper(1.0, 1.5, 0.0)], chain_coupling(2))
    x = np.random.default_rng(1).uniform(-1, 1, (500, 4))
    r = composite_error_bound(true, model, x, np.zeros((500, 2)))
    assert r["bound_paper_form"] < r["measured_error"] <= r["bound"]
    assert r["measured_error"] == pytest.approx(np.sqrt(2) * r["eps"][0], rel=1e-12)


def test_state_dependent_coupling_is_bounded_pointwise():
    import jax

    from phctl.coupling import free_entries
    from phctl.models import StateCoupling

    subs = [SpringMassDamper(1.0, 1.2, 1.7), SpringMassDamper(1.0, 1.5, 1.7)]
    true = Composite(subs, chain_coupling(2))
    wrong = [SpringMassDamper(1.3, 1.0, 1.0), SpringMassDamper(0.8, 1.5, 2.0)]
    cphi = StateCoupling(4, free_entries((2, 2)), width=8, depth=1, key=jax.random.PRNGKey(0))
    model = Composite(wrong, chain_coupling(2), state_coupling=cphi)
    rng = np.random.default_rng(2)
    x, u = rng.uniform(-1, 1, (300, 4)), rng.uniform(-1, 1, (300, 2))
    p = pointwise_terms(true, model, x, u)
    assert np.all(p["measured"] <= p["bound"] * (1 + 1e-12))
    assert np.ptp(p["sigma"][:, 0, 1]) > 0
    assert np.allclose(p["sigma"][:, 0, 1], p["sigma"][:, 1, 0])
    assert np.max(p["gamma"]) > 0
    r = composite_error_bound(true, model, x, u)
    assert r["measured_error"] <= r["bound"]


def _skew_between_parts(rng, dims):
    """A random skew-symmetric matrix, zero on the parts' diagonal blocks."""
    C = np.triu(rng.normal(size=(sum(dims), sum(dims))), 1)
    C = C - C.T
    so = np.cumsum([0, *dims])
    for i in range(len(dims)):
        C[so[i] : so[i + 1], so[i] : so[i + 1]] = 0
    return C


def _terms_by_hand(true, model, x, u, s):
    """Theorem 1's terms at one state, part by part and block by block, in NumPy (float64; the
    systems evaluated on JAX arrays, as their annotations ask)."""
    x, u = jnp.asarray(x), jnp.asarray(u)
    so, co = np.cumsum([0, *true.state_dims]), np.cumsum([0, *true.control_dims])
    k = len(true.subsystems)
    eps, eta, h = np.zeros(k), np.zeros(k), []
    for i, (part, m) in enumerate(zip(true.subsystems, model.subsystems)):
        xi, ui, si = x[so[i] : so[i + 1]], u[co[i] : co[i + 1]], s[so[i] : so[i + 1]]
        eps[i] = np.linalg.norm((np.asarray(part.vector_field(xi, ui)) - np.asarray(m.vector_field(xi, ui))) / si)
        eta[i] = np.linalg.norm((np.asarray(part.grad_hamiltonian(xi)) - np.asarray(m.grad_hamiltonian(xi))) * si)
        h.append(np.asarray(part.grad_hamiltonian(xi)) * si)
    C = np.asarray(true.coupling_at(x)) / np.outer(s, s)
    Cp = np.asarray(model.coupling_at(x)) / np.outer(s, s)
    gamma, sigma = np.zeros((k, k)), np.zeros((k, k))
    for i in range(k):
        for j in range(k):
            if i != j:
                rows, cols = slice(so[i], so[i + 1]), slice(so[j], so[j + 1])
                gamma[i, j] = np.linalg.norm((C[rows, cols] - Cp[rows, cols]) @ h[j])
                sigma[i, j] = np.linalg.norm(Cp[rows, cols], 2)
    measured = np.linalg.norm((np.asarray(true.vector_field(x, u)) - np.asarray(model.vector_field(x, u))) / s)
    return eps, eta, gamma, sigma, measured


@pytest.mark.slow
def test_terms_of_parts_of_different_sizes_match_a_part_by_part_computation(x64):
    # Parts of 4, 2, 2 and 4 coordinates (a pair composed into one part, springs), some repeated,
    # some model parts shared by two true parts: the vectorised terms (one vmap per pair of true
    # part and model, every block of C zero-padded to 4 x 4) against a loop over parts and blocks.
    a, b = SpringMassDamper(1.0, 1.2, 1.7), SpringMassDamper(2.0, 0.5, 0.3)
    inner = Composite([a, b], chain_coupling(2))
    wrong_inner = Composite([SpringMassDamper(1.1, 1.2, 1.5), b], 1.2 * chain_coupling(2))
    rng = np.random.default_rng(3)
    C = _skew_between_parts(rng, (4, 2, 2, 4))
    true = Composite([inner, a, a, inner], C)
    model = Composite(
        [wrong_inner, SpringMassDamper(1.3, 1.2, 1.7), a, inner], C + 0.1 * _skew_between_parts(rng, (4, 2, 2, 4))
    )
    x, u = rng.uniform(-1, 1, (6, 12)), rng.uniform(-1, 1, (6, 6))
    s = rng.uniform(0.5, 2.0, 12)
    p = pointwise_terms(true, model, x, u, scale=s)
    for t in range(len(x)):
        eps, eta, gamma, sigma, measured = _terms_by_hand(true, model, x[t], u[t], s)
        np.testing.assert_allclose(p["eps"][t], eps, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(p["eta"][t], eta, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(p["gamma"][t], gamma, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(p["sigma"][t], sigma, rtol=1e-12, atol=1e-15)
        assert p["measured"][t] == pytest.approx(measured, rel=1e-12)
    assert np.max(p["gamma"]) > 0
    assert np.max(p["eps"][:, 1]) > 0  # a wrong spring
    assert np.max(p["eps"][:, 2]) == 0  # the true spring
    assert np.all(p["measured"] <= p["bound"] * (1 + 1e-12))


def test_combine_terms_batches():
    eps, eta = np.ones((3, 2)), np.full((3, 2), 2.0)
    gamma, sigma = np.zeros((3, 2, 2)), np.tile([[0.0, 1.0], [1.0, 0.0]], (3, 1, 1))
    bound, paper = combine_terms(eps, eta, gamma, sigma)
    assert np.allclose(bound, 2 + 4)
    assert np.allclose(paper, 2 + 4)


def test_sample_states_is_uniform_and_fixed():
    states, controls = np.arange(3 * 11 * 2.0).reshape(3, 11, 2), np.zeros((3, 10, 1))
    x, u = sample_states(states, controls, max_points=100)
    assert x.shape == (30, 2)
    assert u.shape == (30, 1)
    assert not np.isin(states[:, -1], x).all(axis=1).any()
    a, _ = sample_states(states, controls, max_points=7, seed=3)
    b, _ = sample_states(states, controls, max_points=7, seed=3)
    assert a.shape == (7, 2)
    assert np.array_equal(a, b)


def test_mismatched_composites_are_refused():
    two = Composite([SpringMassDamper(1.0, 1.0, 0.0)] * 2, chain_coupling(2))
    three = Composite([SpringMassDamper(1.0, 1.0, 0.0)] * 3, chain_coupling(3))
    with pytest.raises(InvalidInputError, match="3 subsystems"):
        composite_error_bound(three, two, np.zeros((2, 6)), np.zeros((2, 3)))
    with pytest.raises(InvalidInputError, match="not a composite"):
        composite_error_bound(two, SpringMassDamper(1.0, 1.0, 0.0), np.zeros((2, 4)), np.zeros((2, 2)))  # pyright: ignore[reportArgumentType]  # deliberately not a composite
    with pytest.raises(InvalidInputError, match="shape"):
        composite_error_bound(two, two, np.zeros((2, 5)), np.zeros((2, 2)))


def test_cli_bound(cli, small_data, tmp_path):
    d, store = small_data["dir"], ("--store", small_data["store"])
    np.save(tmp_path / "C.npy", small_data["C"])
    assert cli("compose", "m1", "m2", "--coupling", tmp_path / "C.npy", "--name", "bound-known", *store)[0] == 0
    code, out, err = cli("bound", "bound-known", "--data", d / "c.h5", "--json", *store)
    assert code == 0, err
    r = json.loads(out)
    for key in ("bound", "measured_error", "bound_paper_form", "eps", "eta", "gamma", "sigma"):
        assert key in r
    assert 0 < r["measured_error"] <= r["bound"]
    assert len(r["eps"]) == 2
    assert r["num_states"] == 240
    assert r["norm"] == "scaled"
    assert len(r["scale"]) == 4
    code, out, err = cli("bound", "bound-known", "--data", d / "c.h5", "--json", "--norm", "euclidean", *store)
    assert code == 0, err
    euclidean = json.loads(out)
    assert euclidean["norm"] == "euclidean"
    assert "scale" not in euclidean
    assert 0 < euclidean["measured_error"] <= euclidean["bound"]
    assert euclidean["bound"] != pytest.approx(r["bound"], rel=1e-3)  # the data's spreads are not all 1
    code, out, err = cli("bound", "bound-known", "--data", d / "c.h5", "--max-points", "50", *store)
    assert code == 0, err
    assert "measured error" in out
    assert "paper's printed form" in out
    assert "50 states" in out

    bare = tmp_path / "bare.h5"
    with h5py.File(bare, "w") as f:
        f["states"], f["controls"], f.attrs["dt"] = np.zeros((1, 3, 4)), np.zeros((1, 2, 2)), 0.01
    for args, message, expected in (
        (("m1", "--data", d / "c.h5"), "not a composite", 3),
        (("bound-known", "--data", bare), "no true system recorded", 3),
        (("bound-known", "--data", d / "s1.h5"), "not a composite", 3),
        (("bound-known", "--data", d / "c.h5", "--max-points", "0"), "--max-points", 2),  # the command line's
        (("bound-known", "--data", d / "c.h5", "--norm", "l1"), "--norm", 2),
    ):
        code, out, err = cli("bound", *args, *store)
        assert code == expected, (args, err)
        assert out == "", (args, out)
        assert message in err, (args, err)
        assert err.count("\n") == 1, (args, err)
    assert cli("compose", "m1", "m1", "m2", "--coupling", tmp_path / "C3.npy", *store)[0] != 0  # no such file
    np.save(tmp_path / "C3.npy", chain_coupling(3))
    assert cli("compose", "m1", "m1", "m2", "--coupling", tmp_path / "C3.npy", "--name", "three", *store)[0] == 0
    code, _, err = cli("bound", "three", "--data", d / "c.h5", *store)
    assert code == 3
    assert "dimension" in err

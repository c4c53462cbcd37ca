"""Theorem 1 of the paper as a diagnostic: the composite's error from its parts' errors.

For a true composite P_c (subsystems P_i, composition matrix C) and a model of it
P_c,theta (submodels P_i,theta, learned C_phi), at a composite state x_c with
input u_c the proof of Theorem 1 shows

    ||P_c - P_c,theta|| <= sum_i ||P_i - P_i,theta||
                           + sum_{i != j} ( ||(C_ij - C_phi,ij) grad H_j||
                                            + ||C_phi,ij|| ||grad H_j - grad H_j,theta|| )

with everything evaluated at x_c, u_c (P_i at the subsystem's own slice x_i of the
state and its own inputs u_i). Taking maxima over a set of states gives the
theorem's constants

    eps_i     = max ||P_i(x_i, u_i) - P_i,theta(x_i, u_i)||
    eta_i     = max ||grad H_i(x_i) - grad H_i,theta(x_i)||
    gamma_ij  = max ||(C_ij - C_phi,ij) grad H_j(x_j)||      (i != j; the TRUE gradient)
    sigma_ij  = max ||C_phi,ij(x_c)||_2                      (spectral norm; for a constant C_phi
                                                              simply its 2-norm)

and ``bound = sum_i eps_i + sum_{i != j} (gamma_ij + sigma_ij eta_j)``, which holds
at every one of those states.

C and C_phi may depend on the state (``Composite.coupling_at``), as the theorem
allows; gamma_ij and sigma_ij are then maxima over the states like the others.

The paper prints the bound as ``sum_i [eps_i + 2 sum_{j > i} (gamma_ij + sigma_ij
eta_j)]`` (reported here as ``bound_paper_form``). Its last step replaces each
term (j, i), j > i, by the term (i, j), which needs them to be equal; they are
not in general. gamma_ji measures (C_ji - C_phi,ji) grad H_i, a different vector
from the one gamma_ij measures, and although sigma_ji = sigma_ij for a constant
skew-symmetric C_phi (||A^T|| = ||A||), the term (j, i) multiplies it by eta_i, not
eta_j. So when one submodel's gradient is much worse than another's, the printed
form can fall below the error it claims to bound; when the coupling error sits on
the other side it is larger than needed. Only ``bound`` is a bound.

The norms are Euclidean in the state's own units, as the paper's. With ``scale`` (one s_k per
state coordinate, S = diag(s); ``phctl bound``'s default is each coordinate's spread in the
data), every term is the same term in the standardised coordinates z = S^-1 x, where the
theorem holds as it is: vector fields S^-1 f, gradients S grad H, couplings S^-1 C S^-1. The
bound then does not depend on the units of each coordinate; with s = 1 it is the paper's.

Everything here is computed in float64: the models' float32 leaves are cast
(exactly) to float64, so the terms describe the functions the models represent,
free of float32 rounding. The maxima are over the states given (a sample of a
dataset), not over the whole domain the theorem speaks of.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .errors import InvalidInputError
from .simulation import to_float64
from .systems.composite import Composite, group_indices
from .systems.coupling_matrix import block_offsets


def sample_states(states: np.ndarray, controls: np.ndarray, max_points: int = 20_000, seed: int = 0, *, valid=None):
    """The states x_t, t = 0..T-1, with their controls u_t, flattened over trajectories;
    a uniform sample without replacement (fixed ``seed``) of ``max_points`` if there are more.
    ``valid`` [N, T] (ragged data) leaves out the transitions where it is False."""
    N, T1, n = states.shape
    total = N * (T1 - 1)
    x = np.asarray(states)[:, :-1].reshape(total, n)
    u = np.asarray(controls).reshape(total, controls.shape[-1])
    if valid is not None:
        keep = np.asarray(valid).reshape(total)
        x, u, total = x[keep], u[keep], int(keep.sum())
    if max_points < 1:
        raise InvalidInputError(f"max_points must be >= 1, got {max_points}", param="max_points")
    if total > max_points:
        idx = np.sort(np.random.default_rng(seed).choice(total, size=max_points, replace=False))
        x, u = x[idx], u[idx]
    return x, u


def check_compatible(true: Composite, learned: Composite) -> None:
    """Same number of subsystems, each with the same state and control dimensions."""
    for name, m in (("true system", true), ("model", learned)):
        if not isinstance(m, Composite):
            raise InvalidInputError(f"the {name} is not a composite; Theorem 1 bounds compositions of subsystems")
    if len(true.subsystems) != len(learned.subsystems):
        raise InvalidInputError(
            f"the true system has {len(true.subsystems)} subsystems but the model composes {len(learned.subsystems)}"
        )
    for i, (s, m) in enumerate(zip(true.subsystems, learned.subsystems), start=1):
        if (s.state_dim, s.control_dim) != (m.state_dim, m.control_dim):
            raise InvalidInputError(
                f"subsystem {i}: the true system has state dimension {s.state_dim} and {s.control_dim} input(s), "
                f"the submodel {m.state_dim} and {m.control_dim}"
            )


@eqx.filter_jit
def _pointwise_jit(true: Composite, learned: Composite, x, u, scale):
    return jax.vmap(lambda xi, ui: _pointwise_one(true, learned, xi, ui, scale))(x, u)


def _part_pairs(true: Composite, learned: Composite):
    """Per distinct (true part, submodel) pair: (true part, submodel, members [k_g], state index
    [k_g, n_g], control index [k_g, m_g]), static. A chain of ten parts made of two kinds of
    pair is two groups, each evaluated by one ``vmap``, not ten copies in the program."""
    pairs = tuple(zip(true.assignment, learned.assignment))
    distinct = list(dict.fromkeys(pairs))
    assignment = tuple(distinct.index(p) for p in pairs)
    dims = tuple((true.models[a].state_dim, true.models[a].control_dim) for a, _ in distinct)
    return [
        (true.models[a], learned.models[b], np.array([i for i, g in enumerate(assignment) if g == j]), si, ci)
        for j, ((a, b), (si, ci)) in enumerate(zip(distinct, group_indices(assignment, dims)))
    ]


def _blocks(dims: tuple[int, ...]) -> np.ndarray:
    """[k, d] with d the largest part's dimension: the state indices of each part, padded with
    n (one past the last coordinate, which :func:`_pointwise_one` fills with zeros)."""
    so, d = block_offsets(dims), max(dims)
    idx = np.full((len(dims), d), so[-1], np.int32)
    for i, n_i in enumerate(dims):
        idx[i, :n_i] = np.arange(so[i], so[i + 1])
    return idx


def _pointwise_one(true: Composite, learned: Composite, x, u, s):
    """The terms at one state, in the coordinates z = x / s.

    The parts' terms are one ``vmap`` per distinct pair of true part and submodel; the pairs'
    terms are one batched product and one batched spectral norm over every block (i, j) of C,
    each block zero-padded to the largest part's dimension (which changes neither norm)."""
    k = len(true.subsystems)
    eps, eta = jnp.zeros(k, x.dtype), jnp.zeros(k, x.dtype)
    h_true, h_model = jnp.zeros_like(x), jnp.zeros_like(x)  # grad H of the composites
    f_true, f_model = jnp.zeros_like(x), jnp.zeros_like(x)  # their uncoupled vector fields
    for part, m, members, si, ci in _part_pairs(true, learned):
        xi, ui, sg = x[si], u[ci], s[si]
        h, ht = jax.vmap(part.grad_hamiltonian)(xi), jax.vmap(m.grad_hamiltonian)(xi)
        f = jax.vmap(part.vector_field_from_grad)(xi, h, ui)
        ft = jax.vmap(m.vector_field_from_grad)(xi, ht, ui)
        eps = eps.at[members].set(jnp.linalg.norm((f - ft) / sg, axis=-1))
        eta = eta.at[members].set(jnp.linalg.norm((h - ht) * sg, axis=-1))
        h_true, h_model = h_true.at[si].set(h), h_model.at[si].set(ht)
        f_true, f_model = f_true.at[si].set(f), f_model.at[si].set(ft)
    # the composites' vector fields from the same terms (Composite.vector_field_from_grad)
    field_true = f_true + true.apply_coupling(h_true, x)
    field_model = f_model + learned.apply_coupling(h_model, x)
    idx = _blocks(true.state_dims)
    scaled = [c / (s[:, None] * s[None, :]) for c in (true.coupling_at(x), learned.coupling_at(x))]  # S^-1 C S^-1
    C, Cp = (jnp.pad(c, ((0, 1), (0, 1)))[idx[:, None, :, None], idx[None, :, None, :]] for c in scaled)  # [k, k, d, d]
    off = jnp.asarray(~np.eye(k, dtype=bool))  # diagonal blocks of C are zero by definition
    h_scaled = jnp.append(h_true * s, 0.0)  # the last entry: the padding's zero
    gamma = jnp.linalg.norm(jnp.einsum("ijab,jb->ija", C - Cp, h_scaled[idx]), axis=-1)
    sigma = jnp.linalg.norm(Cp, 2, axis=(-2, -1))
    measured = jnp.linalg.norm((field_true - field_model) / s)
    return {
        "eps": eps,
        "eta": eta,
        "gamma": jnp.where(off, gamma, 0.0),
        "sigma": jnp.where(off, sigma, 0.0),
        "measured": measured,
    }


def combine_terms(eps, eta, gamma, sigma):
    """(rigorous bound, paper's printed form) from the constants; works on any leading batch axes."""
    eps, eta, gamma, sigma = (np.asarray(a, np.float64) for a in (eps, eta, gamma, sigma))
    k = eps.shape[-1]
    off = ~np.eye(k, dtype=bool)
    pair = gamma + sigma * eta[..., None, :]  # (i, j): gamma_ij + sigma_ij eta_j
    bound = eps.sum(-1) + np.where(off, pair, 0.0).sum((-2, -1))
    upper = np.triu(np.ones((k, k), bool), 1)
    paper = eps.sum(-1) + 2.0 * np.where(upper, pair, 0.0).sum((-2, -1))
    return bound, paper


def pointwise_terms(true: Composite, learned: Composite, x, u, *, scale=None) -> dict[str, np.ndarray]:
    """Every term of the proof's inequality at each state (arrays with a leading axis B), in
    the coordinates x / ``scale`` (None: the state's own).

    Returns eps, eta [B, k]; gamma, sigma [B, k, k] (zero diagonal); measured [B]
    (||P_c - P_c,theta||); bound [B] (the right-hand side at that state, which is
    >= measured up to float64 rounding); bound_paper_form [B].
    """
    check_compatible(true, learned)
    x, u = np.asarray(x), np.asarray(u)
    if x.ndim != 2 or x.shape[1] != true.state_dim:
        raise InvalidInputError(f"states have shape {x.shape}; the composite needs (B, {true.state_dim})")
    if u.ndim != 2 or u.shape != (x.shape[0], true.control_dim):
        raise InvalidInputError(
            f"controls have shape {u.shape}; the composite needs ({x.shape[0]}, {true.control_dim})"
        )
    s = np.ones(true.state_dim) if scale is None else np.asarray(scale, np.float64)
    if s.shape != (true.state_dim,) or not np.all(np.isfinite(s) & (s > 0)):
        raise InvalidInputError(f"scale: {true.state_dim} finite positive values are needed, one per coordinate")
    with jax.enable_x64(True):
        out = _pointwise_jit(
            to_float64(true), to_float64(learned), np.asarray(x, np.float64), np.asarray(u, np.float64), s
        )
        out = {key: np.asarray(v, np.float64) for key, v in out.items()}
    out["bound"], out["bound_paper_form"] = combine_terms(out["eps"], out["eta"], out["gamma"], out["sigma"])
    return out


def composite_error_bound(true: Composite, learned: Composite, x, u, *, scale=None) -> dict:
    """Theorem 1's constants over the states ``x`` [B, n_c] with inputs ``u`` [B, m_c], in the
    coordinates x / ``scale`` (None: the state's own units, the paper's norms).

    ``true`` and ``learned`` are composites of any port-Hamiltonian subsystems (true
    systems and PHNNs alike). Returns plain floats and lists: eps, eta (per
    subsystem), gamma, sigma (k x k, zero diagonal), bound, bound_paper_form,
    measured_error (max over the states of ||P_c - P_c,theta||), measured_error_mean,
    pointwise_bound_max (max over the states of the right-hand side at each state:
    a tighter bound on the same states), the three parts of ``bound``, and
    num_states.
    """
    p = pointwise_terms(true, learned, x, u, scale=scale)
    eps, eta = p["eps"].max(0), p["eta"].max(0)
    gamma, sigma = p["gamma"].max(0), p["sigma"].max(0)
    bound, paper = combine_terms(eps, eta, gamma, sigma)
    k = eps.shape[0]
    off = ~np.eye(k, dtype=bool)
    return {
        "num_states": int(p["measured"].shape[0]),
        "num_subsystems": k,
        "measured_error": float(p["measured"].max()),
        "measured_error_mean": float(p["measured"].mean()),
        "bound": float(bound),
        "bound_paper_form": float(paper),
        "pointwise_bound_max": float(p["bound"].max()),
        "subsystem_term": float(eps.sum()),
        "coupling_term": float(gamma[off].sum()),
        "gradient_term": float((sigma * eta[None, :])[off].sum()),
        "eps": eps.tolist(),
        "eta": eta.tolist(),
        "gamma": gamma.tolist(),
        "sigma": sigma.tolist(),
    }

"""Is a learned energy identifiable from one part's data? A first-order check.

Subsystem data determine the vector field f(x) = (J - R(x)) grad H(x) + G(x) u, not H
and R separately. Linearised at a state, f = (J - R) Q x with Q the Hessian of H. A
second model (R + D_R, Q + D_Q) of the same class gives the same f to first order when

    (J - R) D_Q - D_R Q = 0,

D_R symmetric inside the pattern the model class allows R (``dissipation_on``,
``dissipation_diagonal``), D_Q symmetric inside the pattern it allows the Hessian (any
symmetric matrix for a general H; the diagonal blocks of q and p for a separable
H = V(q) + T(p)). Each solution (D_R, D_Q) is a direction in which the energy can move
while the part's data stay the same, and every composite, which sees grad H through C,
moves with it. The number of such directions is the dimension of the null space of
that linear map; zero means the energy is identifiable to first order. With J learned too
(``structure="general"``), D_J skew-symmetric joins them: D_J Q + (J - R) D_Q - D_R Q = 0.

``free_directions`` counts them for given J, R, Q; ``check_model`` does it for a PHNN
at its own R and Hessian averaged over states. What this does and does not prove is
in docs/identifiability.md.
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import numpy as np

# Relative singular values below this count as zero (the structural null directions come
# out at ~1e-16; float32-trained models' averages are computed in float64).
TOLERANCE = 1e-6


@dataclasses.dataclass(frozen=True)
class Identifiability:
    """The answer of ``free_directions``.

    Attributes:
        free_directions: the null space's dimension; 0 means identifiable to first order.
        unknowns: the free entries of (D_R, D_Q) the model class allows.
        margin: the smallest relative singular value counted as non-zero (how far the
            identified directions are from being free); None when every direction is free.
    """

    free_directions: int
    unknowns: int
    margin: float | None

    @property
    def identifiable(self) -> bool:
        return self.free_directions == 0

    def to_json(self) -> dict:
        return {
            "first_order": True,
            "free_directions": self.free_directions,
            "unknowns": self.unknowns,
            "margin": self.margin,
        }


def symmetric_basis(pattern: np.ndarray) -> list[np.ndarray]:
    """One symmetric unit matrix E_ij + E_ji (i <= j) per allowed entry of a symmetric 0/1 ``pattern``."""
    n = pattern.shape[0]
    basis = []
    for i in range(n):
        for j in range(i, n):
            if pattern[i, j] or pattern[j, i]:
                E = np.zeros((n, n))
                E[i, j] = E[j, i] = 1.0
                basis.append(E)
    return basis


def skew_basis(n: int) -> list[np.ndarray]:
    """One skew-symmetric unit matrix E_ij - E_ji (i < j) per pair of coordinates."""
    basis = []
    for i in range(n):
        for j in range(i + 1, n):
            E = np.zeros((n, n))
            E[i, j], E[j, i] = 1.0, -1.0
            basis.append(E)
    return basis


def free_directions(
    J, R, Q, r_pattern, q_pattern, *, tol: float = TOLERANCE, offset: int = 0, learned_structure: int = 0
) -> Identifiability:
    """Dimension of {(D_R, D_Q) : (J - R) D_Q - D_R Q = 0} within the given patterns (with
    ``learned_structure`` n > 0, {(D_J, D_R, D_Q) : D_J Q + (J - R) D_Q - D_R Q = 0}, D_J any
    skew-symmetric n x n block: a learned J).

    Arguments:
        J, R, Q: (n, n) arrays: the structure, the dissipation and the Hessian of H.
        r_pattern: (n, n) 0/1: where D_R may be non-zero (where the class lets R vary).
        q_pattern: (n, n) 0/1: where D_Q may be non-zero.
        tol: relative singular values below it count as zero.
        offset: patterns smaller than J are one part's block of a composite, from this state
            index on (J, R, Q the composite's, C included in J): the part's free directions
            given the rest of the composite.

    Returns:
        An ``Identifiability``.
    """
    J, R, Q = (np.asarray(a, np.float64) for a in (J, R, Q))
    A = J - R

    def placed(E):
        if E.shape == A.shape:
            return E
        out = np.zeros_like(A)
        out[offset : offset + E.shape[0], offset : offset + E.shape[1]] = E
        return out

    columns = [(A @ placed(E)).ravel() for E in symmetric_basis(np.asarray(q_pattern))]
    columns += [(-placed(E) @ Q).ravel() for E in symmetric_basis(np.asarray(r_pattern))]
    columns += [(placed(E) @ Q).ravel() for E in skew_basis(learned_structure)]
    if not columns:
        return Identifiability(0, 0, None)
    M = np.stack(columns, axis=1)
    M = M / np.maximum(np.linalg.norm(M, axis=0), np.finfo(np.float64).tiny)  # each unknown on one scale
    s = np.linalg.svd(M, compute_uv=False)
    s = np.concatenate([s, np.zeros(M.shape[1] - s.size)])  # more unknowns than equations: zeros
    rel = s / s[0] if s[0] > 0 else np.zeros_like(s)
    kept = rel[rel >= tol]
    return Identifiability(int(np.sum(rel < tol)), M.shape[1], float(kept.min()) if kept.size else None)


def patterns(config) -> tuple[np.ndarray, np.ndarray]:
    """(R's pattern, the Hessian's pattern) a ``PHNNConfig`` allows."""
    n = config.state_dim
    r = np.zeros((n, n), bool)
    if config.dissipation != "none":
        rows, cols = config.dissipation_entries()
        # R = L L^T: with L's entries in S x S (lower triangle), R fills S x S, unless L is diagonal.
        on = np.asarray(sorted(set(rows.tolist())), int)
        if config.dissipation_diagonal:
            r[on, on] = True
        else:
            r[np.ix_(on, on)] = True
    if config.hamiltonian == "separable":
        q = np.zeros((n, n), bool)
        for group in (config.positions, config.momenta):
            q[np.ix_(group, group)] = True
    else:
        q = np.ones((n, n), bool)
    return r, q


def linearisation_points(states: np.ndarray, state_dim: int, max_points: int = 2000) -> np.ndarray:
    """Up to ``max_points`` finite states of ``states`` (any leading shape), evenly spaced:
    deterministic, and spread over every trajectory."""
    x = np.asarray(states).reshape(-1, state_dim)
    x = x[np.isfinite(x).all(axis=1)]
    if len(x) > max_points:
        x = x[np.linspace(0, len(x) - 1, max_points).round().astype(int)]
    return x


@eqx.filter_jit
def linear_samples(model, xs):
    """(J, R at each of ``xs``, the Hessian of H at each), in one compiled program."""
    R = jax.vmap(model.dissipation)(xs)
    Q = jax.vmap(jax.hessian(model.hamiltonian))(xs)
    if _learned_structure(model.config if hasattr(model, "config") else None):  # J(x): its mean, as R's
        return jax.vmap(model.structure)(xs).mean(0), R, Q
    return model.structure(xs[0]), R, Q


def linearisation(model, states: np.ndarray, max_points: int = 2000) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(J, mean R, mean Hessian of H) of ``model`` over up to ``max_points`` of ``states`` (any leading shape)."""
    xs = linearisation_points(states, model.state_dim, max_points).astype(model.J.dtype)
    return mean_linearisation(*linear_samples(model, xs))


def mean_linearisation(J, R, Q) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``linear_samples``' answer as (J, mean R, mean Hessian), averaged in float64."""
    return np.asarray(J, np.float64), np.asarray(R, np.float64).mean(0), np.asarray(Q, np.float64).mean(0)


def check_model(model, states: np.ndarray) -> tuple[Identifiability, dict[str, object] | None]:
    """The first-order check for a PHNN at its own R and Hessian averaged over ``states``.

    Returns:
        (the answer, the simplest change of its config that leaves no free direction at the
        same R and Hessian, as config field values, or None if none of those helps or
        none is needed).
    """
    from ._phnn import units_of

    return check_linearisation(dataclasses.replace(model.config, units=units_of(model)), *linearisation(model, states))


def standardised_linearisation(config, J, R, Q) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(J, R, Q) of a model with units in the standardised state z = (x - center) / scale and
    time t / time_scale, with h = H / energy_scale: T E S^-1 J S^-1, T E S^-1 R S^-1 and
    S Q S / E, the linearisation the networks see. A change of the data's units changes S, T and
    E with the data, and leaves these as they were; without units, (J, R, Q) as they are."""
    units = config.units
    if units is None:
        return J, R, Q
    s = np.asarray(units.scale, np.float64)
    outer = np.outer(s, s)
    factor = units.time_scale * units.energy_scale
    return factor * J / outer, factor * R / outer, Q * outer / units.energy_scale


def _learned_structure(config) -> int:
    """The state dimension of a config whose J is learned (structure general), else 0."""
    return config.state_dim if getattr(config, "structure", None) == "general" else 0


def check_linearisation(config, J, R, Q) -> tuple[Identifiability, dict[str, object] | None]:
    """``check_model`` for a config at a given (J, mean R, mean Hessian), in the standardised
    units of a model with units (:func:`standardised_linearisation`): the answer and its margin do not
    depend on the data's units."""
    J, R, Q = standardised_linearisation(config, J, R, Q)
    result = free_directions(J, R, Q, *patterns(config), learned_structure=_learned_structure(config))
    if result.identifiable:
        return result, None
    for change in _stricter_classes(config):
        alternative = dataclasses.replace(config, **change)
        r_pattern, q_pattern = patterns(alternative)
        if free_directions(J, np.where(r_pattern, R, 0.0), Q, r_pattern, q_pattern).identifiable:
            return result, change
    return result, None


def _stricter_classes(config) -> list[dict[str, object]]:
    """Config changes that narrow R or H, the single ones first."""
    singles: list[dict[str, object]] = []
    if config.structure == "general":  # no narrower R or H pins an energy whose J is learned
        return singles
    if config.structure in ("canonical", "interleaved") and config.dissipation_on != "momenta":
        singles.append({"dissipation_on": "momenta"})
    if not config.dissipation_diagonal and config.dissipation != "none":
        singles.append({"dissipation_diagonal": True})
    if config.hamiltonian == "general" and config.state_dim % 2 == 0:
        singles.append({"hamiltonian": "separable"})
    pairs = [{**a, **b} for i, a in enumerate(singles) for b in singles[i + 1 :]]
    return singles + pairs


def check_within(config, J, R, Q, offset: int, scale) -> tuple[Identifiability, dict[str, object] | None]:
    """The first-order check for a part of ``config`` learned inside a composite: (J, R, Q) the
    composite's linearisation (C in J), the part's block from state index ``offset``, ``scale``
    [n_c] the composite data's scale per coordinate (the check runs in those standardised units,
    as :func:`check_linearisation` runs in a model's). Only the part's (D_R, D_Q) may move: the
    frozen parts and C are known, and C ties the part's grad H to its neighbours' equations, so
    the assembly can determine directions the part's own data leave free. Returns the answer
    and the simplest stricter class of the part that leaves none, as in :func:`check_linearisation`."""
    s = np.asarray(scale, np.float64)
    outer = np.outer(s, s)
    J, R, Q = np.asarray(J, np.float64) / outer, np.asarray(R, np.float64) / outer, np.asarray(Q, np.float64) * outer
    result = free_directions(J, R, Q, *patterns(config), offset=offset, learned_structure=_learned_structure(config))
    if result.identifiable:
        return result, None
    n = config.state_dim
    block = slice(offset, offset + n)
    for change in _stricter_classes(config):
        r_pattern, q_pattern = patterns(dataclasses.replace(config, **change))
        narrowed = R.copy()
        narrowed[block, block] = np.where(r_pattern, R[block, block], 0.0)
        if free_directions(J, narrowed, Q, r_pattern, q_pattern, offset=offset).identifiable:
            return result, change
    return result, None

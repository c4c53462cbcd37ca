"""Learning a constant composition matrix C from a few transitions (paper section 5.2).

Each transition (x, u, x') of the composite system gives n_c linear equations in
the free entries of C:

    (x' - x) / dt - [(J~ - R) grad H + G u](x, u)  ~=  C grad H(x)

(the paper's displayed equation prints "+ G u": a sign typo). C is skew-symmetric
with zero diagonal blocks, so the unknowns are the entries above the diagonal in
the off-diagonal blocks that ``block_mask`` allows.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from .errors import InvalidInputError
from .systems.composite import Composite, _offsets


def free_entries(dims: tuple[int, ...], block_mask: np.ndarray | None = None) -> list[tuple[int, int]]:
    """(a, b) with a < b in an allowed off-diagonal block: the unknowns of C."""
    k = len(dims)
    if block_mask is None:
        block_mask = ~np.eye(k, dtype=bool)
    block_mask = np.asarray(block_mask, dtype=bool)
    if block_mask.shape != (k, k):
        raise InvalidInputError(f"coupling mask has shape {block_mask.shape}; {k} subsystems need ({k}, {k})")
    o = _offsets(dims)
    entries = []
    for I in range(k):
        for J in range(I + 1, k):
            if block_mask[I, J] or block_mask[J, I]:
                entries.extend((a, b) for a in range(o[I], o[I + 1]) for b in range(o[J], o[J + 1]))
    return entries


def chain_mask(k: int) -> np.ndarray:
    """Neighbours only: subsystem i may couple to i - 1 and i + 1."""
    i = np.arange(k)
    return np.abs(i[:, None] - i[None, :]) == 1


def min_transitions(dims: tuple[int, ...], block_mask: np.ndarray | None = None) -> int:
    return max(1, math.ceil(len(free_entries(dims, block_mask)) / sum(dims)))


@eqx.filter_jit
def _gradients_and_drift(uncoupled: Composite, x, u):
    h = jax.vmap(uncoupled.grad_hamiltonian)(x)
    drift = jax.vmap(uncoupled.uncoupled_vector_field_from_grad)(x, h, u)
    return h, drift


def fit_coupling_lstsq(subsystems, x, u, xn, dt: float, block_mask: np.ndarray | None = None) -> np.ndarray:
    """Least-squares C (float64, exactly skew-symmetric) from transitions x, u -> xn."""
    subsystems = tuple(subsystems)
    dims = tuple(s.state_dim for s in subsystems)
    nc = sum(dims)
    entries = free_entries(dims, block_mask)
    if not entries:
        return np.zeros((nc, nc))
    N = x.shape[0]
    need = min_transitions(dims, block_mask)
    if N < need:
        raise InvalidInputError(
            f"{N} transition(s) give {N * nc} equations for {len(entries)} unknown entries of C; "
            f"use --transitions {need} or more, or a --mask / --chain that allows fewer blocks"
        )
    uncoupled = Composite(subsystems, jnp.zeros((nc, nc)))
    h, drift = _gradients_and_drift(uncoupled, jnp.asarray(x), jnp.asarray(u))
    h, drift = np.asarray(h, np.float64), np.asarray(drift, np.float64)
    target = (np.asarray(xn, np.float64) - np.asarray(x, np.float64)) / dt - drift
    A = np.zeros((N, nc, len(entries)))
    for k, (a, b) in enumerate(entries):
        A[:, a, k] = h[:, b]
        A[:, b, k] = -h[:, a]
    A, target = A.reshape(N * nc, -1), target.reshape(-1)
    coef, _, rank, _ = np.linalg.lstsq(A, target, rcond=None)
    if rank < len(entries):
        raise InvalidInputError(
            f"the {N} transitions determine only {rank} of the {len(entries)} unknown entries of C; "
            "use more --transitions, or a --mask / --chain that allows fewer blocks"
        )
    C = np.zeros((nc, nc))
    for (a, b), c in zip(entries, coef):
        C[a, b], C[b, a] = c, -c
    return C


def sample_transitions(states: np.ndarray, controls: np.ndarray, count: int, seed: int):
    """``count`` transitions drawn uniformly without replacement from all trajectories."""
    N, T1, n = states.shape
    total = N * (T1 - 1)
    if count < 1:
        raise InvalidInputError(f"--transitions must be >= 1, got {count}")
    if count > total:
        raise InvalidInputError(f"--transitions {count} exceeds the {total} transitions in the data")
    idx = np.random.default_rng(seed).choice(total, size=count, replace=False)
    i, t = np.divmod(idx, T1 - 1)
    return states[i, t], controls[i, t], states[i, t + 1]

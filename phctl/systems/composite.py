"""Composition of port-Hamiltonian systems (paper section 5.1).

H_c = sum_i H_i(x_i); R_c and G_c block-diagonal; J_c = blockdiag(J_i) + C with C
skew-symmetric and zero on its diagonal blocks. The vector field is evaluated
block by block plus C grad H_c, so no dense block-diagonal matrix is formed.
"""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import jax.scipy.linalg as jsl
import numpy as np
from jaxtyping import Array, Float

from ..errors import InvalidInputError
from .base import AbstractPortHamiltonian


def _offsets(dims: tuple[int, ...]) -> list[int]:
    return [int(v) for v in np.concatenate([[0], np.cumsum(dims)])]


class Composite(AbstractPortHamiltonian):
    """Subsystems joined by a composition matrix C. Construct through :func:`compose`,
    which checks C; the constructor does not, so C may be a traced value."""

    subsystems: tuple[AbstractPortHamiltonian, ...]
    coupling: Float[Array, "nc nc"]
    state_dim: int = eqx.field(static=True)
    control_dim: int = eqx.field(static=True)

    def __init__(self, subsystems, coupling):
        self.subsystems = tuple(subsystems)
        self.coupling = jnp.asarray(coupling)
        self.state_dim = sum(s.state_dim for s in self.subsystems)
        self.control_dim = sum(s.control_dim for s in self.subsystems)

    @property
    def state_dims(self) -> tuple[int, ...]:
        return tuple(s.state_dim for s in self.subsystems)

    @property
    def control_dims(self) -> tuple[int, ...]:
        return tuple(s.control_dim for s in self.subsystems)

    def _split(self, v, dims):
        o = _offsets(dims)
        return [v[o[i] : o[i + 1]] for i in range(len(dims))]

    def hamiltonian(self, x):
        xs = self._split(x, self.state_dims)
        return sum(s.hamiltonian(xi) for s, xi in zip(self.subsystems, xs))

    def grad_hamiltonian(self, x):
        xs = self._split(x, self.state_dims)
        return jnp.concatenate([s.grad_hamiltonian(xi) for s, xi in zip(self.subsystems, xs)])

    def structure(self, x):
        xs = self._split(x, self.state_dims)
        return jsl.block_diag(*[s.structure(xi) for s, xi in zip(self.subsystems, xs)]) + self.coupling

    def uncoupled_structure(self, x):
        """blockdiag(J_i): the structure without the composition term (J~ in the paper)."""
        xs = self._split(x, self.state_dims)
        return jsl.block_diag(*[s.structure(xi) for s, xi in zip(self.subsystems, xs)])

    def dissipation(self, x):
        xs = self._split(x, self.state_dims)
        return jsl.block_diag(*[s.dissipation(xi) for s, xi in zip(self.subsystems, xs)])

    def input_matrix(self, x):
        xs = self._split(x, self.state_dims)
        blocks = [s.input_matrix(xi) for s, xi in zip(self.subsystems, xs)]
        out = jnp.zeros((self.state_dim, self.control_dim), x.dtype)
        ro, co = _offsets(self.state_dims), _offsets(self.control_dims)
        for i, b in enumerate(blocks):
            out = out.at[ro[i] : ro[i + 1], co[i] : co[i + 1]].set(b)
        return out

    def uncoupled_vector_field_from_grad(self, x, h, u):
        """Each subsystem's own (J_i - R_i) h_i + G_i u_i, stacked."""
        xs = self._split(x, self.state_dims)
        hs = self._split(h, self.state_dims)
        us = self._split(u, self.control_dims)
        return jnp.concatenate(
            [s.vector_field_from_grad(xi, hi, ui) for s, xi, hi, ui in zip(self.subsystems, xs, hs, us)]
        )

    def vector_field_from_grad(self, x, h, u):
        return self.uncoupled_vector_field_from_grad(x, h, u) + self.coupling @ h


def check_coupling(C: np.ndarray, dims: tuple[int, ...], *, tol: float = 1e-6) -> None:
    """Refuse a composition matrix that is not n_c x n_c, skew-symmetric, zero on diagonal blocks.

    ``tol`` is relative to the largest entry, so a C written in float32 passes.
    """
    nc = int(sum(dims))
    if C.ndim != 2 or C.shape != (nc, nc):
        raise InvalidInputError(
            f"coupling has shape {tuple(C.shape)} but the subsystems' states have {nc} "
            f"dimensions in all ({' + '.join(map(str, dims))}); give a {nc}x{nc} matrix"
        )
    if not np.issubdtype(C.dtype, np.number) or np.iscomplexobj(C):
        raise InvalidInputError(f"coupling must hold real numbers, got dtype {C.dtype}")
    if not np.all(np.isfinite(C)):
        raise InvalidInputError("coupling contains NaN or inf")
    scale = max(1.0, float(np.max(np.abs(C))))
    asym = float(np.max(np.abs(C + C.T))) if nc else 0.0
    if asym > tol * scale:
        i, j = np.unravel_index(int(np.argmax(np.abs(C + C.T))), C.shape)
        raise InvalidInputError(
            f"coupling is not skew-symmetric: C[{i},{j}] + C[{j},{i}] = {C[i, j] + C[j, i]:.3g} "
            "(need C = -C^T)"
        )
    o = _offsets(dims)
    for b in range(len(dims)):
        block = C[o[b] : o[b + 1], o[b] : o[b + 1]]
        if block.size and float(np.max(np.abs(block))) > tol * scale:
            raise InvalidInputError(
                f"coupling has non-zero entries in diagonal block {b + 1} (rows/columns "
                f"{o[b]}..{o[b + 1] - 1}); a composition term must not change a subsystem's own J"
            )


def compose(subsystems, coupling) -> Composite:
    """Join subsystems (true systems or PHNNs alike) through a checked composition matrix."""
    subsystems = tuple(subsystems)
    check_coupling(np.asarray(coupling), tuple(s.state_dim for s in subsystems))
    return Composite(subsystems, coupling)


def chain_coupling(k: int, dims: int = 2) -> np.ndarray:
    """The paper's chain: spring i+1 pushes mass i, mass i stretches spring i+1.

    For subsystems with states (dq_i, p_i): C[p_i, dq_{i+1}] = 1 and
    C[dq_{i+1}, p_i] = -1 for i = 1..k-1.
    """
    if dims != 2:
        raise InvalidInputError("the chain coupling is defined for 2-dimensional (dq, p) subsystems")
    n = 2 * k
    C = np.zeros((n, n))
    for i in range(k - 1):
        C[2 * i + 1, 2 * (i + 1)] = 1.0
        C[2 * (i + 1), 2 * i + 1] = -1.0
    return C

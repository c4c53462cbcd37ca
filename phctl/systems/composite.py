"""Composition of port-Hamiltonian systems (paper section 5.1).

H_c = sum_i H_i(x_i); R_c and G_c block-diagonal; J_c = blockdiag(J_i) + C with C
skew-symmetric and zero on its diagonal blocks. The vector field is evaluated
block by block (one vmapped call per distinct submodel) plus C grad H_c as a
sparse product, so no dense n_c x n_c matrix is formed and the cost is linear in
the number of subsystems.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Literal, overload

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl
import numpy as np
from jax.typing import ArrayLike
from jaxtyping import Array, Float, Int

from ..errors import InvalidInputError
from .base import AbstractPortHamiltonian


def _offsets(dims: tuple[int, ...]) -> list[int]:
    return [int(v) for v in np.concatenate([[0], np.cumsum(dims)])]


@dataclasses.dataclass(frozen=True)
class SparseCoupling:
    """C in coordinate form: C[rows[k], cols[k]] = vals[k] (both triangles listed).

    ``vals`` may be a traced array (the coupling fits differentiate through it);
    ``rows`` and ``cols`` are concrete integer arrays.
    """

    shape: tuple[int, int]
    rows: np.ndarray
    cols: np.ndarray
    vals: ArrayLike

    @classmethod
    def from_dense(cls, C) -> SparseCoupling:
        C = np.asarray(C)
        rows, cols = np.nonzero(C)
        return cls(tuple(C.shape), rows, cols, C[rows, cols])

    @classmethod
    def from_upper(cls, shape, rows, cols, vals) -> SparseCoupling:
        """From the entries above the diagonal; the lower triangle is their negative."""
        rows, cols = np.asarray(rows, int), np.asarray(cols, int)
        if isinstance(vals, jax.Array):  # traced by a fit, or on a device already
            both = jnp.concatenate([jnp.asarray(vals), -jnp.asarray(vals)])
        else:  # NumPy in JAX's dtype (float32 without x64), as jnp gave, without compiling a program
            vals = np.asarray(vals)
            vals = vals.astype(jax.dtypes.canonicalize_dtype(vals.dtype))
            both = np.concatenate([vals, -vals])
        return cls(tuple(shape), np.concatenate([rows, cols]), np.concatenate([cols, rows]), both)

    def to_dense(self):
        return jnp.zeros(self.shape, jnp.asarray(self.vals).dtype).at[self.rows, self.cols].add(self.vals)


class StateCoupling(eqx.Module):
    """A state-dependent composition term C_phi(x_c) (paper 5.2, general case).

    An MLP of the composite state gives the entries above the diagonal in the
    allowed off-diagonal blocks; the entries below are their negatives. So C_phi(x)
    is skew-symmetric with zero diagonal blocks for every x, by construction.
    """

    net: eqx.nn.MLP
    upper_rows: tuple[int, ...] = eqx.field(static=True)
    upper_cols: tuple[int, ...] = eqx.field(static=True)
    width: int = eqx.field(static=True)
    depth: int = eqx.field(static=True)

    def __init__(self, state_dim: int, entries, *, width: int = 32, depth: int = 2, key):
        self.upper_rows = tuple(int(a) for a, _ in entries)
        self.upper_cols = tuple(int(b) for _, b in entries)
        self.width, self.depth = width, depth
        self.net = eqx.nn.MLP(state_dim, max(1, len(entries)), width, depth, activation=jnp.tanh, key=key)

    def values(self, x):
        return self.net(x)[: len(self.upper_rows)]

    def apply(self, x, h):
        c = self.values(x)
        a, b = np.asarray(self.upper_rows, int), np.asarray(self.upper_cols, int)
        return jnp.zeros_like(h).at[a].add(c * h[b]).at[b].add(-c * h[a])

    def dense(self, x):
        c = self.values(x)
        a, b = np.asarray(self.upper_rows, int), np.asarray(self.upper_cols, int)
        return jnp.zeros((x.shape[0], x.shape[0]), x.dtype).at[a, b].set(c).at[b, a].set(-c)


@functools.lru_cache(maxsize=64)
def _group_indices(assignment: tuple[int, ...], dims: tuple[tuple[int, int], ...]):
    """Per distinct model j (state and control dimensions ``dims[j]``), the state and control
    indices of its members, [k_j, n_j] and [k_j, m_j]. Cached: every traced evaluation of a
    composite's vector field asks, and a 1,000-part composite builds them in milliseconds."""
    so = _offsets(tuple(dims[a][0] for a in assignment))
    co = _offsets(tuple(dims[a][1] for a in assignment))
    out = []
    for j, (_, m) in enumerate(dims):
        members = np.array([i for i, a in enumerate(assignment) if a == j], dtype=np.int64)
        sidx = (np.asarray(so)[members][:, None] + np.arange(dims[j][0])).astype(np.int32)
        cidx = (np.asarray(co)[members][:, None] + np.arange(m)).astype(np.int32).reshape(len(members), m)
        for a in (sidx, cidx):
            a.setflags(write=False)  # shared by every caller
        out.append((sidx, cidx))
    return tuple(out)


def _same_model(a, b) -> bool:
    """Whether two subsystems are equal: the same structure and static fields, equal leaves.

    Compared on the host: ``eqx.tree_equal`` on arrays runs (and first compiles) an equality
    program per leaf shape, which took a tenth of a second per pair of loaded submodels.
    """
    if a is b:
        return True
    if type(a) is not type(b):
        return False
    leaves_a, tree_a = jax.tree_util.tree_flatten(a)
    leaves_b, tree_b = jax.tree_util.tree_flatten(b)
    if tree_a != tree_b:
        return False
    for x, y in zip(leaves_a, leaves_b):
        if isinstance(x, (jax.Array, np.ndarray)) or isinstance(y, (jax.Array, np.ndarray)):
            try:
                x, y = np.asarray(x), np.asarray(y)
            except (jax.errors.TracerArrayConversionError, jax.errors.ConcretizationTypeError):
                return False  # traced leaves: treat as distinct
            if x.shape != y.shape or x.dtype != y.dtype or not np.array_equal(x, y):
                return False
        elif x is not y and x != y:
            return False
    return True


class Composite(AbstractPortHamiltonian):
    """Subsystems joined by a composition matrix C. Construct through :func:`compose`,
    which checks C; the constructor does not, so C may hold traced values.

    Subsystems that share one model are evaluated together with one ``jax.vmap``
    per distinct model, and C is applied as a sparse operator, so the cost of the
    vector field grows linearly with the number of subsystems.
    """

    models: tuple[AbstractPortHamiltonian, ...]  # the distinct subsystem models
    assignment: tuple[int, ...] = eqx.field(static=True)  # subsystem i is models[assignment[i]]
    coupling_rows: Int[Array, " nnz"]
    coupling_cols: Int[Array, " nnz"]
    coupling_vals: Float[Array, " nnz"]
    state_coupling: StateCoupling | None  # C(x) = constant part + C_phi(x)
    state_dim: int = eqx.field(static=True)
    control_dim: int = eqx.field(static=True)

    def __init__(self, subsystems, coupling, state_coupling: StateCoupling | None = None):
        models, assignment = [], []
        for sub in subsystems:
            for j, m in enumerate(models):
                if _same_model(m, sub):
                    assignment.append(j)
                    break
            else:
                models.append(sub)
                assignment.append(len(models) - 1)
        self.models, self.assignment = tuple(models), tuple(assignment)
        sparse = coupling if isinstance(coupling, SparseCoupling) else SparseCoupling.from_dense(coupling)
        # device_put, not jnp.asarray, for NumPy: this JAX compiles a program per shape lifted.
        self.coupling_rows = jax.device_put(np.asarray(sparse.rows, np.int32))
        self.coupling_cols = jax.device_put(np.asarray(sparse.cols, np.int32))
        vals = sparse.vals
        self.coupling_vals = jnp.asarray(vals) if isinstance(vals, jax.Array) else jax.device_put(np.asarray(vals))
        self.state_coupling = state_coupling
        self.state_dim = sum(m.state_dim for m in self.subsystems)
        self.control_dim = sum(m.control_dim for m in self.subsystems)

    @property
    def subsystems(self) -> tuple[AbstractPortHamiltonian, ...]:
        return tuple(self.models[a] for a in self.assignment)

    def coupling_at(self, x) -> Float[Array, "nc nc"]:
        """C(x) as a dense matrix: the constant part plus any state-dependent term."""
        return self.coupling if self.state_coupling is None else self.coupling + self.state_coupling.dense(x)

    @property
    def coupling(self) -> Float[Array, "nc nc"]:
        """The constant C as a dense matrix (for inspection and small systems; the dynamics
        never form it). A state-dependent term is in :meth:`coupling_at`."""
        return (
            jnp.zeros((self.state_dim, self.state_dim), self.coupling_vals.dtype)
            .at[self.coupling_rows, self.coupling_cols]
            .add(self.coupling_vals)
        )

    @property
    def state_dims(self) -> tuple[int, ...]:
        return tuple(s.state_dim for s in self.subsystems)

    @property
    def control_dims(self) -> tuple[int, ...]:
        return tuple(s.control_dim for s in self.subsystems)

    def _groups(self):
        """(model, state index [k_g, n_g], control index [k_g, m_g]) per distinct model (static)."""
        dims = tuple((m.state_dim, m.control_dim) for m in self.models)
        return [(m, sidx, cidx) for m, (sidx, cidx) in zip(self.models, _group_indices(self.assignment, dims))]

    def _split(self, v, dims):
        o = _offsets(dims)
        return [v[o[i] : o[i + 1]] for i in range(len(dims))]

    def hamiltonian(self, x):
        return sum(jnp.sum(jax.vmap(m.hamiltonian)(x[si])) for m, si, _ in self._groups())

    def grad_hamiltonian(self, x):
        h = jnp.zeros_like(x)
        for m, si, _ in self._groups():
            h = h.at[si].set(jax.vmap(m.grad_hamiltonian)(x[si]))
        return h

    def apply_coupling(self, h, x=None):
        """C(x) h, the constant part as a sparse product (linear in the non-zeros of C)."""
        out = jax.ops.segment_sum(
            self.coupling_vals * h[self.coupling_cols], self.coupling_rows, num_segments=self.state_dim
        )
        if self.state_coupling is not None:
            out = out + self.state_coupling.apply(x, h)
        return out

    def structure(self, x):
        return self.uncoupled_structure(x) + self.coupling_at(x)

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
        f = jnp.zeros_like(x)
        for m, si, ci in self._groups():
            f = f.at[si].set(jax.vmap(m.vector_field_from_grad)(x[si], h[si], u[ci]))
        return f

    def vector_field_from_grad(self, x, h, u):
        return self.uncoupled_vector_field_from_grad(x, h, u) + self.apply_coupling(h, x)

    def output_from_grad(self, x, h):
        y = jnp.zeros((self.control_dim,), x.dtype)
        for m, si, ci in self._groups():
            y = y.at[ci].set(jax.vmap(m.output_from_grad)(x[si], h[si]))
        return y


def check_coupling(C, dims: tuple[int, ...], *, tol: float = 1e-6) -> None:
    """Refuse a composition matrix that is not n_c x n_c, skew-symmetric, zero on diagonal blocks.

    ``C`` is a dense array or a :class:`SparseCoupling`. ``tol`` is relative to the
    largest entry, so a C written in float32 passes.
    """
    nc = int(sum(dims))
    sparse = C if isinstance(C, SparseCoupling) else None
    shape = sparse.shape if sparse else np.shape(C)
    if len(shape) != 2 or tuple(shape) != (nc, nc):
        raise InvalidInputError(
            f"coupling has shape {tuple(shape)} but the subsystems' states have {nc} "
            f"dimensions in all ({_dims_text(dims)}); give a {nc}x{nc} matrix"
        )
    vals = np.asarray(sparse.vals if sparse else C)
    if not np.issubdtype(vals.dtype, np.number) or np.iscomplexobj(vals):
        raise InvalidInputError(f"coupling must hold real numbers, got dtype {vals.dtype}")
    if not np.all(np.isfinite(vals)):
        raise InvalidInputError("coupling contains NaN or inf")
    if sparse is None:
        sparse = SparseCoupling.from_dense(np.asarray(C, dtype=np.float64))
    rows, cols, vals = np.asarray(sparse.rows), np.asarray(sparse.cols), np.asarray(sparse.vals, np.float64)
    if rows.size and (rows.min() < 0 or cols.min() < 0 or rows.max() >= nc or cols.max() >= nc):
        raise InvalidInputError(f"coupling has an entry outside its {nc}x{nc} shape")
    scale = max(1.0, float(np.max(np.abs(vals), initial=0.0)))
    # Skew symmetry on the coordinates: C + C^T, summed over duplicate entries.
    keys = np.concatenate([rows * nc + cols, cols * nc + rows])
    uniq, inv = np.unique(keys, return_inverse=True)
    total = np.zeros(uniq.size)
    np.add.at(total, inv, np.concatenate([vals, vals]))
    if total.size and np.max(np.abs(total)) > tol * scale:
        k = int(np.argmax(np.abs(total)))
        i, j = divmod(int(uniq[k]), nc)
        raise InvalidInputError(
            f"coupling is not skew-symmetric: C[{i},{j}] + C[{j},{i}] = {total[k]:.3g} (need C = -C^T)"
        )
    block = np.repeat(np.arange(len(dims)), dims)
    inside = (block[rows] == block[cols]) & (np.abs(vals) > tol * scale)
    if np.any(inside):
        b = int(block[rows[np.argmax(inside)]])
        o = _offsets(dims)
        raise InvalidInputError(
            f"coupling has non-zero entries in diagonal block {b + 1} (rows/columns "
            f"{o[b]}..{o[b + 1] - 1}); a composition term must not change a subsystem's own J"
        )


def _dims_text(dims) -> str:
    if len(dims) > 6:
        return f"{len(dims)} subsystems"
    return " + ".join(map(str, dims))


def compose(subsystems, coupling) -> Composite:
    """Join subsystems (true systems or PHNNs alike) through a checked composition matrix
    (dense, or a :class:`SparseCoupling`)."""
    subsystems = tuple(subsystems)
    check_coupling(coupling, tuple(s.state_dim for s in subsystems))
    return Composite(subsystems, coupling)


@overload
def chain_coupling(k: int, dims: int = 2, *, sparse: Literal[True]) -> SparseCoupling: ...
@overload
def chain_coupling(k: int, dims: int = 2, *, sparse: Literal[False] = False) -> np.ndarray: ...
@overload
def chain_coupling(k: int, dims: int = 2, *, sparse: bool = False) -> SparseCoupling | np.ndarray: ...
def chain_coupling(k: int, dims: int = 2, *, sparse: bool = False) -> SparseCoupling | np.ndarray:
    """The paper's chain: spring i+1 pushes mass i, mass i stretches spring i+1.

    For subsystems with states (dq_i, p_i): C[p_i, dq_{i+1}] = 1 and
    C[dq_{i+1}, p_i] = -1 for i = 1..k-1. Dense, or a SparseCoupling.
    """
    if dims != 2:
        raise InvalidInputError("the chain coupling is defined for 2-dimensional (dq, p) subsystems")
    n = 2 * k
    i = np.arange(k - 1)
    coupling = SparseCoupling.from_upper((n, n), 2 * i + 1, 2 * (i + 1), np.ones(k - 1))
    if sparse:
        return SparseCoupling(coupling.shape, coupling.rows, coupling.cols, np.asarray(coupling.vals))
    C = np.zeros((n, n))
    C[coupling.rows, coupling.cols] = np.asarray(coupling.vals)
    return C

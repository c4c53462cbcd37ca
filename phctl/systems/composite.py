"""Composition of port-Hamiltonian systems (paper section 5.1).

H_c = sum_i H_i(x_i); R_c and G_c block-diagonal; J_c = blockdiag(J_i) + C with C
skew-symmetric and zero on its diagonal blocks. The vector field is evaluated
block by block (one vmapped call per distinct submodel) plus C grad H_c as a
sparse product, so no dense n_c x n_c matrix is formed and the cost is linear in
the number of subsystems.
"""

from __future__ import annotations

import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import jax.scipy.linalg as jsl
import numpy as np
from jaxtyping import Array, Float, Int

from .._runtime.host import to_device
from ..models import StateCoupling
from .base import AbstractPortHamiltonian
from .coupling_matrix import SparseCoupling, block_offsets, check_coupling


@functools.lru_cache(maxsize=64)
def group_indices(assignment: tuple[int, ...], dims: tuple[tuple[int, int], ...]):
    """Per distinct model j (state and control dimensions ``dims[j]``), the state and control
    indices of its members, [k_j, n_j] and [k_j, m_j]. Cached: every traced evaluation of a
    composite's vector field asks, and a 1,000-part composite builds them in milliseconds."""
    so = block_offsets(tuple(dims[a][0] for a in assignment))
    co = block_offsets(tuple(dims[a][1] for a in assignment))
    out = []
    for j, (_, m) in enumerate(dims):
        members = np.array([i for i, a in enumerate(assignment) if a == j], dtype=np.int64)
        sidx = (np.asarray(so)[members][:, None] + np.arange(dims[j][0])).astype(np.int32)
        cidx = (np.asarray(co)[members][:, None] + np.arange(m)).astype(np.int32).reshape(len(members), m)
        for a in (sidx, cidx):
            a.setflags(write=False)  # shared by every caller
        out.append((sidx, cidx))
    return tuple(out)


def _ungroup(blocks, indices) -> Float[Array, " n"]:
    """The vector whose entries ``indices[g]`` [k_g, d_g] are ``blocks[g]`` [k_g, d_g], for index
    sets that together cover 0..n-1 once: one gather of the concatenated blocks, not a scatter
    into zeros per group (the same values; fewer operations to trace, differentiate and compile)."""
    flat = np.concatenate([np.asarray(i).reshape(-1) for i in indices])
    values = jnp.concatenate([b.reshape(-1) for b in blocks])
    if np.array_equal(flat, np.arange(len(flat))):
        return values
    return values[np.argsort(flat)]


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
        self.coupling_rows = to_device(sparse.rows, np.int32)
        self.coupling_cols = to_device(sparse.cols, np.int32)
        vals = sparse.vals
        self.coupling_vals = jnp.asarray(vals) if isinstance(vals, jax.Array) else to_device(np.asarray(vals))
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
    def sparse_coupling(self) -> SparseCoupling:
        """The constant C as coordinates (both triangles)."""
        return SparseCoupling(
            (self.state_dim, self.state_dim),
            np.asarray(self.coupling_rows),
            np.asarray(self.coupling_cols),
            np.asarray(self.coupling_vals),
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
        return [(m, sidx, cidx) for m, (sidx, cidx) in zip(self.models, group_indices(self.assignment, dims))]

    def _split(self, v, dims):
        o = block_offsets(dims)
        return [v[o[i] : o[i + 1]] for i in range(len(dims))]

    def hamiltonian(self, x):
        return sum(jnp.sum(jax.vmap(m.hamiltonian)(x[si])) for m, si, _ in self._groups())

    def grad_hamiltonian(self, x):
        groups = self._groups()
        return _ungroup([jax.vmap(m.grad_hamiltonian)(x[si]) for m, si, _ in groups], [si for _, si, _ in groups])

    @property
    def transforms_coupling(self) -> bool:
        return any(m.transforms_coupling for m in self.models)

    def _grouped(self, method: str, x, y):
        """Each subsystem's ``method``(x_i, y_i) (efforts_to_canonical or flows_from_canonical), stacked."""
        groups = self._groups()
        return _ungroup(
            [jax.vmap(getattr(m, method))(x[si], y[si]) if m.transforms_coupling else y[si] for m, si, _ in groups],
            [si for _, si, _ in groups],
        )

    def efforts_to_canonical(self, x, h):
        return self._grouped("efforts_to_canonical", x, h) if self.transforms_coupling else h

    def flows_from_canonical(self, x, f):
        return self._grouped("flows_from_canonical", x, f) if self.transforms_coupling else f

    def apply_coupling(self, h, x=None):
        """C(x) h, the constant part as a sparse product (linear in the non-zeros of C); with a
        part whose state is not its (q, p) (``transforms_coupling``), T(x) C(x) T(x)^T h."""
        if not self.transforms_coupling:
            return self._apply_coupling(h, x)
        if x is None:
            raise ValueError("a composite with a linkage part couples through T(x): apply_coupling needs x")
        return self.flows_from_canonical(x, self._apply_coupling(self.efforts_to_canonical(x, h), x))

    def _apply_coupling(self, h, x=None):
        out = jax.ops.segment_sum(
            self.coupling_vals * h[self.coupling_cols], self.coupling_rows, num_segments=self.state_dim
        )
        if self.state_coupling is not None:
            out = out + self.state_coupling.apply(x, h)
        return out

    def structure(self, x):
        if self.transforms_coupling:  # T C T^T, column by column of the identity
            eye = jnp.eye(self.state_dim, dtype=x.dtype)
            return self.uncoupled_structure(x) + jax.vmap(lambda e: self.apply_coupling(e, x), out_axes=1)(eye)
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
        ro, co = block_offsets(self.state_dims), block_offsets(self.control_dims)
        for i, b in enumerate(blocks):
            out = out.at[ro[i] : ro[i + 1], co[i] : co[i + 1]].set(b)
        return out

    def uncoupled_vector_field_from_grad(self, x, h, u):
        """Each subsystem's own (J_i - R_i) h_i + G_i u_i, stacked."""
        groups = self._groups()
        return _ungroup(
            [jax.vmap(m.vector_field_from_grad)(x[si], h[si], u[ci]) for m, si, ci in groups],
            [si for _, si, _ in groups],
        )

    def vector_field_from_grad(self, x, h, u):
        return self.uncoupled_vector_field_from_grad(x, h, u) + self.apply_coupling(h, x)

    def output_from_grad(self, x, h):
        groups = self._groups()
        return _ungroup(
            [jax.vmap(m.output_from_grad)(x[si], h[si]) for m, si, _ in groups], [ci for _, _, ci in groups]
        )


def assemble(subsystems, coupling) -> Composite:
    """Join subsystems (true systems or PHNNs alike) through a checked composition matrix
    (dense, or a :class:`SparseCoupling`)."""
    subsystems = tuple(subsystems)
    check_coupling(coupling, tuple(s.state_dim for s in subsystems))
    return Composite(subsystems, coupling)

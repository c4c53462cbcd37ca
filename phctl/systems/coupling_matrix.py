"""The composition matrix C of a composite (paper section 5.1): its sparse form, the checks
that make it a valid interconnection (skew-symmetric, zero on the diagonal blocks), the
paper's chain, and its JSON codec (stored in composite objects and data files).
"""

from __future__ import annotations

import dataclasses
from typing import Literal, overload

import jax
import jax.numpy as jnp
import numpy as np
from jax.typing import ArrayLike

from ..errors import InvalidInputError


def block_offsets(dims: tuple[int, ...]) -> list[int]:
    """Where each block of sizes ``dims`` starts in the stacked vector, and its end: [0, d0, d0 + d1, ...]."""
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
        o = block_offsets(dims)
        raise InvalidInputError(
            f"coupling has non-zero entries in diagonal block {b + 1} (rows/columns "
            f"{o[b]}..{o[b + 1] - 1}); a composition term must not change a subsystem's own J"
        )


def _dims_text(dims) -> str:
    if len(dims) > 6:
        return f"{len(dims)} subsystems"
    return " + ".join(map(str, dims))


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


def coupling_to_json(C) -> dict:
    """{"shape": [n, n], "upper": [[i, j, C_ij], ...]}: the non-zero entries above the diagonal."""
    import numpy as np

    C = getattr(C, "sparse_coupling", C)  # a Composite's own C
    if isinstance(C, SparseCoupling):
        rows, cols, vals, shape = np.asarray(C.rows), np.asarray(C.cols), np.asarray(C.vals, np.float64), C.shape
    else:
        C = np.asarray(C, np.float64)
        rows, cols = np.nonzero(C)
        vals, shape = C[rows, cols], C.shape
    keep = (rows < cols) & (vals != 0)
    order = np.lexsort((cols[keep], rows[keep]))
    r, c, v = rows[keep][order], cols[keep][order], vals[keep][order]
    return {"shape": [int(shape[0]), int(shape[1])], "upper": [[int(a), int(b), float(x)] for a, b, x in zip(r, c, v)]}


def coupling_from_json(obj: dict) -> SparseCoupling:
    import numpy as np

    upper = np.asarray(obj["upper"], dtype=np.float64).reshape(-1, 3)
    sc = SparseCoupling.from_upper(tuple(obj["shape"]), upper[:, 0].astype(int), upper[:, 1].astype(int), upper[:, 2])
    return SparseCoupling(sc.shape, sc.rows, sc.cols, np.asarray(sc.vals))

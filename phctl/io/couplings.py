"""Coupling and matrix files: dense .npy, sparse .npz (scipy.sparse's coo/csr/csc layout)."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..errors import InvalidInputError
from ..systems import SparseCoupling
from .atomic import atomic_path


def load_matrix(path: str | os.PathLike, what: str = "coupling") -> np.ndarray:
    """A finite, real, 2-D float64 matrix from a .npy file.

    Arguments:
        path: the .npy file (written by ``numpy.save``).
        what: what the matrix is, for the messages ("coupling", "structure", "mask").

    Returns:
        The matrix in float64. Anything else is an InvalidInputError naming the problem.
    """
    path = Path(path)
    if not path.exists():
        raise InvalidInputError(f"{path}: no such file (the {what} matrix, saved with numpy.save)")
    try:
        arr = np.load(path, allow_pickle=False)
    except (ValueError, OSError, EOFError) as e:
        raise InvalidInputError(f"{path}: not a readable .npy array ({e})") from None
    if isinstance(arr, np.lib.npyio.NpzFile):
        arr.close()
        raise InvalidInputError(f"{path}: expected a .npy array, got an .npz archive")
    if arr.dtype.kind not in "fiub":
        raise InvalidInputError(f"{path}: the {what} matrix must hold real numbers, got dtype {arr.dtype}")
    if arr.ndim != 2:
        raise InvalidInputError(f"{path}: the {what} matrix must be 2-D, got shape {arr.shape}")
    arr = arr.astype(np.float64)
    if not np.all(np.isfinite(arr)):
        raise InvalidInputError(f"{path}: the {what} matrix contains NaN or inf")
    return arr


def load_coupling(path: str | os.PathLike) -> np.ndarray | SparseCoupling:
    """C from a dense .npy, or from a sparse .npz as ``scipy.sparse.save_npz`` writes it (coo, csr, csc)."""
    path = Path(path)
    if path.suffix != ".npz":
        return load_matrix(path)
    if not path.exists():
        raise InvalidInputError(f"{path}: no such file (the coupling matrix)")
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (ValueError, OSError, EOFError) as e:
        raise InvalidInputError(f"{path}: not a readable .npz archive ({e})") from None
    try:
        fmt = arrays["format"].item()
        fmt = fmt.decode() if isinstance(fmt, bytes) else str(fmt)
        shape = tuple(int(v) for v in arrays["shape"])
        data = np.asarray(arrays["data"])
        if fmt == "coo":
            rows, cols = arrays["row"], arrays["col"]
        elif fmt in ("csr", "csc"):
            indptr, indices = arrays["indptr"], arrays["indices"]
            major = np.repeat(np.arange(len(indptr) - 1), np.diff(indptr))
            rows, cols = (major, indices) if fmt == "csr" else (indices, major)
        else:
            raise InvalidInputError(f"{path}: sparse format {fmt!r} is not supported; save it as coo, csr or csc")
    except KeyError as e:
        raise InvalidInputError(
            f"{path}: not a scipy.sparse .npz (missing {e}); save with scipy.sparse.save_npz"
        ) from None
    if len(shape) != 2 or data.dtype.kind not in "fiub":
        raise InvalidInputError(f"{path}: expected a 2-D real sparse matrix")
    rows, cols = np.asarray(rows, np.int64), np.asarray(cols, np.int64)
    if not (rows.shape == cols.shape == data.shape):
        raise InvalidInputError(f"{path}: row, column and data arrays differ in length")
    return SparseCoupling((shape[0], shape[1]), rows, cols, data.astype(np.float64))


def save_coupling(path: str | os.PathLike, C) -> None:
    """Write C atomically: dense .npy, or sparse .npz that ``scipy.sparse.load_npz`` reads."""
    path = Path(path)
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        if path.suffix == ".npz":
            sc = C if isinstance(C, SparseCoupling) else SparseCoupling.from_dense(C)
            np.savez(
                f,
                format=np.array(b"coo"),
                shape=np.array(sc.shape),
                row=np.asarray(sc.rows, np.int32),
                col=np.asarray(sc.cols, np.int32),
                data=np.asarray(sc.vals, np.float64),
            )
        else:
            np.save(f, C.to_dense() if isinstance(C, SparseCoupling) else np.asarray(C))

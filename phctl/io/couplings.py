"""Coupling and matrix files: dense .npy, sparse .npz (scipy.sparse's coo/csr/csc layout)."""

from __future__ import annotations

import math
import os
import zipfile
from pathlib import Path

import numpy as np

from .._runtime.precision import beyond_range, range_text
from ..errors import InvalidInputError
from ..systems import SparseCoupling
from .atomic import atomic_path

# The most a coupling or matrix file may hold, as float64 (a dense 20,000 x 20,000 C, the largest a
# system of 10,000 two-coordinate parts has, is 3.2 GB); checked from the arrays' headers before any
# is read, so that a header that promises more than the file holds allocates nothing.
MAX_MATRIX_BYTES = 4 * 2**30


def _header(f) -> tuple[int, np.dtype]:
    """(the number of elements, the dtype) a .npy header promises; ``f`` is left at the data."""
    version = np.lib.format.read_magic(f)
    if version == (1, 0):
        shape, _, dtype = np.lib.format.read_array_header_1_0(f)
    elif version == (2, 0):
        shape, _, dtype = np.lib.format.read_array_header_2_0(f)
    else:
        raise ValueError(f".npy format version {version[0]}.{version[1]} is not supported; save it with numpy.save")
    return math.prod(shape), dtype


def _check_sizes(path: Path) -> None:
    """Refuse a .npy or .npz whose arrays promise more than the file holds, or than MAX_MATRIX_BYTES."""
    total = 0
    try:
        with open(path, "rb") as f:
            magic = f.read(6)
        if magic.startswith(b"PK\x03\x04"):  # an .npz, as np.load tells them apart
            with zipfile.ZipFile(path) as z:
                for info in z.infolist():
                    with z.open(info) as f:
                        count, dtype = _header(f)
                    need = count * dtype.itemsize
                    if need > info.file_size:
                        raise InvalidInputError(
                            f"{path}: array {info.filename[:40]!r} promises {need:,} bytes but holds {info.file_size:,}"
                        )
                    total += count * max(dtype.itemsize, 8)
        elif magic == b"\x93NUMPY":
            with open(path, "rb") as f:
                count, dtype = _header(f)
                held = path.stat().st_size - f.tell()
            need = count * dtype.itemsize
            if need > held:
                raise InvalidInputError(f"{path}: the array promises {need:,} bytes but the file holds {held:,}")
            total = count * max(dtype.itemsize, 8)
    except (ValueError, OSError, EOFError, RuntimeError, NotImplementedError, zipfile.BadZipFile) as e:
        raise InvalidInputError(f"{path}: not a readable .npy / .npz array ({e})") from None
    if total > MAX_MATRIX_BYTES:
        raise InvalidInputError(
            f"{path}: its arrays take {total:,} bytes as float64; a matrix file holds at most "
            f"{MAX_MATRIX_BYTES // 2**30} GiB (save a large C sparse, as .npz)"
        )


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
    _check_sizes(path)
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


def load_coupling(path: str | os.PathLike, *, x64: bool = False) -> np.ndarray | SparseCoupling:
    """C from a dense .npy, or from a sparse .npz as ``scipy.sparse.save_npz`` writes it (coo, csr, csc).

    Every entry must stay finite in the compute dtype: float32, or float64 under ``x64``.
    """
    C = _load_coupling(Path(path))
    bad = beyond_range(C.vals if isinstance(C, SparseCoupling) else C, x64)
    if bad is not None:
        raise InvalidInputError(f"{path}: the coupling has an entry of {bad:g}, {range_text(x64)}", param="x64")
    return C


def _load_coupling(path: Path) -> np.ndarray | SparseCoupling:
    if path.suffix != ".npz":
        return load_matrix(path)
    if not path.exists():
        raise InvalidInputError(f"{path}: no such file (the coupling matrix)")
    _check_sizes(path)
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
            major, indices = _compressed(path, arrays["indptr"], arrays["indices"])
            rows, cols = (major, indices) if fmt == "csr" else (indices, major)
        else:
            raise InvalidInputError(f"{path}: sparse format {fmt!r} is not supported; save it as coo, csr or csc")
    except KeyError as e:
        raise InvalidInputError(
            f"{path}: not a scipy.sparse .npz (missing {e}); save with scipy.sparse.save_npz"
        ) from None
    except (TypeError, ValueError, IndexError) as e:  # format, shape or indices of the wrong kind
        raise InvalidInputError(f"{path}: not a scipy.sparse .npz ({e}); save with scipy.sparse.save_npz") from None
    if len(shape) != 2 or data.dtype.kind not in "fiub":
        raise InvalidInputError(f"{path}: expected a 2-D real sparse matrix")
    if not np.all(np.isfinite(data.astype(np.float64))):
        raise InvalidInputError(f"{path}: the coupling matrix contains NaN or inf")
    rows, cols = np.asarray(rows, np.int64), np.asarray(cols, np.int64)
    if not (rows.shape == cols.shape == data.shape):
        raise InvalidInputError(f"{path}: row, column and data arrays differ in length")
    return SparseCoupling((shape[0], shape[1]), rows, cols, data.astype(np.float64))


def _compressed(path: Path, indptr, indices) -> tuple[np.ndarray, np.ndarray]:
    """The major index of each entry of a csr / csc layout, and its indices, once indptr is checked."""
    indptr, indices = np.asarray(indptr, np.int64), np.asarray(indices)
    if indptr.ndim != 1 or indptr.size < 1 or indptr[0] != 0 or indptr[-1] != len(indices):
        raise InvalidInputError(f"{path}: its indptr does not index its {len(indices)} entries")
    if np.any(np.diff(indptr) < 0):
        raise InvalidInputError(f"{path}: its indptr decreases")
    return np.repeat(np.arange(len(indptr) - 1), np.diff(indptr)), indices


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

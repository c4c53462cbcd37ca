"""Float32 or float64: the cast of data for computation and the one switch between them.

phctl computes in float32 unless asked for float64 (``x64``) or handed a float64
model; then JAX's ``jax_enable_x64`` is on for the work and restored after, so the
setting never leaks into whatever runs next in the same process.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator

import jax
import numpy as np

from ..errors import InvalidInputError
from .numbers import number_dtype

compute_dtype = number_dtype  # float64 under ``x64``, else float32: one definition, NumPy only (numbers)


def current_dtype() -> np.dtype:
    """The dtype JAX computes in now: :func:`compute_dtype` of ``jax_enable_x64`` (float64 within
    :func:`precision`'s x64 body or under JAX_ENABLE_X64=1, else float32)."""
    return compute_dtype(bool(jax.config.read("jax_enable_x64")))


def as_compute_dtype(*arrays, x64: bool = False) -> list:
    """Cast arrays (None passes through) to the compute dtype, refusing values it cannot hold.

    Arguments:
        *arrays: NumPy arrays or None.
        x64: cast to float64 instead of float32.

    Returns:
        A list of the cast arrays, in order.
    """
    dtype = compute_dtype(x64)
    out = []
    for a in arrays:
        if a is None:
            out.append(None)
            continue
        with np.errstate(over="ignore"):
            b = np.asarray(a, dtype=dtype)
        if not np.all(np.isfinite(b)):
            hint = "rescale the data" if x64 else "rescale the data, or compute in float64 (x64)"
            raise InvalidInputError(
                f"data values exceed {dtype.name}'s range (about {np.finfo(dtype).max:.2g}); {hint}",
                param=() if x64 else "x64",
            )
        out.append(b)
    return out


def beyond_range(values, x64: bool = False) -> float | None:
    """The first of ``values`` (numbers, in float64) that is not finite once cast to the compute
    dtype (float32 overflows above about 3.4e38), or None where every one is; casts quietly."""
    a = np.asarray(values, np.float64).reshape(-1)
    with np.errstate(over="ignore", invalid="ignore"):
        bad = ~np.isfinite(a.astype(compute_dtype(x64)))
    return float(a[np.argmax(bad)]) if bad.any() else None


def range_text(x64: bool = False) -> str:
    """ "beyond float32's range (about 3.4e+38); ..., or compute in float64 (x64)": what to say of a
    value :func:`beyond_range` found (the caller says what the value is and passes param="x64")."""
    dtype = compute_dtype(x64)
    hint = "" if x64 else ", or compute in float64 (x64)"
    return f"beyond {dtype.name}'s range (about {np.finfo(dtype).max:.2g}); give a smaller value{hint}"


@contextlib.contextmanager
def precision(x64: bool) -> Iterator[bool]:
    """Run the body in float64 when ``x64`` (restored after); yields whether it is float64.

    Without ``x64`` the body runs as JAX already runs (float64 under JAX_ENABLE_X64=1).
    """
    if x64:
        with jax.enable_x64(True):
            yield True
    else:
        yield bool(jax.config.read("jax_enable_x64"))

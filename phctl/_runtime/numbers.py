"""Numbers given on the command line: finite in the dtype phctl computes in, or refused.

One check for every number a flag carries, whether click parsed it (``--gain``, ``--lr``, ...;
:class:`phctl.cli.app.Command` checks them all) or phctl parses it out of a flag's text
(``--x0 1,2``, ``--target arm.theta=1``): a number that is NaN or infinite, or that overflows
the compute dtype (float32 unless ``x64``: above about 3.4e38), is a usage error (exit 2), in
one line, before anything is read or computed. NumPy only (no JAX), so that a usage error
answers without importing JAX.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from ..errors import UsageError

SEED_MAX = 2**32 - 1  # seeds are 0..2^32-1 (uint32): what NumPy's and JAX's generators take alike
INT_MAX = 2**63 - 1  # any other whole number must fit an int64


def number_dtype(x64: bool) -> np.dtype:
    """float64 under ``x64``, else float32: the compute dtype's one definition
    (``phctl._runtime.precision.compute_dtype`` is this function), here so that it needs no JAX."""
    return np.dtype(np.float64 if x64 else np.float32)


def check_number(value: float, what: str, x64: bool = False, *, param: str | tuple[str, ...] | None = None) -> float:
    """``value`` as a float, if it is finite once cast to the compute dtype; else a UsageError.

    Arguments:
        value: the number.
        what: how the message names it: a flag (``--gain``) or a library parameter (``gain``,
            with ``param="gain"``, which the command line writes as the flag).
        x64: the compute dtype is float64 (else float32).
        param: passed on to the UsageError.
    """
    number = float(value)
    dtype = number_dtype(x64)
    with np.errstate(over="ignore", invalid="ignore"):
        cast = np.asarray(number, np.float64).astype(dtype)
    if np.isfinite(cast):
        return number
    if not np.isfinite(number):
        raise UsageError(f"{what} {number} is not a finite number", param=param)
    hint = "" if x64 else ", or compute in float64 (--x64)"
    raise UsageError(
        f"{what} {number:g} is beyond {dtype.name}'s range (about {np.finfo(dtype).max:.2g}): "
        f"give a smaller number{hint}",
        param=param,
    )


def check_numbers(values: Iterable[float], what: str, x64: bool = False, *, param=None) -> tuple[float, ...]:
    """Each of ``values`` through :func:`check_number`."""
    return tuple(check_number(v, what, x64, param=param) for v in values)


def parse_number(text: str, what: str, x64: bool = False, *, param=None) -> float:
    """A number written in a flag's text (``1.5``, ``-2e-3``), checked by :func:`check_number`."""
    try:
        number = float(text)
    except ValueError:
        raise UsageError(f"{what} takes numbers, got {text.strip()!r}", param=param) from None
    return check_number(number, what, x64, param=param)


def parse_numbers(text: str, what: str, x64: bool = False, *, param=None) -> tuple[float, ...]:
    """Comma-separated numbers (``0,0,0.5``), each checked by :func:`check_number`."""
    parts = text.split(",")
    if not text.strip() or any(not p.strip() for p in parts):
        raise UsageError(f"{what} takes comma-separated numbers like 0,0,0.5, got {text!r}", param=param)
    return tuple(parse_number(p, what, x64, param=param) for p in parts)


def check_whole(value: int, what: str, *, seed: bool = False, param=None) -> int:
    """``value`` if it is a seed (0..2^32-1, with ``seed``) or fits an int64; else a UsageError."""
    low, high = (0, SEED_MAX) if seed else (-INT_MAX - 1, INT_MAX)
    if not low <= value <= high:
        kind = "a seed" if seed else "a whole number"
        raise UsageError(f"{what} {value} is out of range: {kind} lies in {low}..{high}", param=param)
    return value

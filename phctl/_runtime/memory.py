"""``--max-memory``: how much of an ensemble's predictions ``estimate`` and ``rollout`` hold at once.

An ensemble's members predict every trajectory together, and for a large composite their
predictions outgrow memory long before one model's do (10 members of a 1,000-part chain,
256 states of 500 steps: about 20 GB). So the trajectories are predicted in chunks, each
small enough that its predictions and the intermediates computed from them stay under the
bound, and the results are put together from the chunks (:mod:`phctl.ensemble`). Here only
the arithmetic of the bound, without NumPy or JAX, so that a bad ``--max-memory`` is refused
before JAX is imported.
"""

from __future__ import annotations

import math
import re

from ..errors import UsageError

DEFAULT_MAX_MEMORY = 2 * 2**30  # 2 GiB: "2G"
_UNITS = {"": 1, "K": 2**10, "M": 2**20, "G": 2**30, "T": 2**40}
_SYNTAX = re.compile(r"\s*(\d+(?:\.\d*)?|\.\d+)\s*([KMGT]?)(?:I?B)?\s*", re.IGNORECASE)


def parse_bytes(text: str | int, *, param: str = "max_memory") -> int:
    """A number of bytes: an int, or text like ``2G``, ``512M``, ``1.5GB``, ``800K``, ``1000000``.

    The suffixes are binary (K = 1024, M = 1024^2, G = 1024^3, T = 1024^4), with an optional
    ``B`` or ``iB`` after them, in either case. A UsageError for anything else, and for 0.
    """
    if isinstance(text, bool):
        raise UsageError(f"{param} takes a number of bytes like 2G, got {text!r}", param=param)
    if isinstance(text, int):
        number = text
    else:
        found = _SYNTAX.fullmatch(text)
        if found is None:
            raise UsageError(
                f"{param} takes a number of bytes with an optional K, M or G (binary: 1K = 1024), like 2G or "
                f"512M, got {text!r}",
                param=param,
            )
        number = math.floor(float(found.group(1)) * _UNITS[found.group(2).upper()])
    if number < 1:
        raise UsageError(f"{param} must be at least 1 byte, got {text!r}", param=param)
    return number


def format_bytes(count: float, *, up: bool = False) -> str:
    """``count`` bytes in the syntax :func:`parse_bytes` reads, to two significant digits (at least
    ``count`` with ``up``): ``1.3G``, ``640M``, ``12K``, ``900``."""
    for suffix in ("T", "G", "M", "K"):
        unit = _UNITS[suffix]
        if count >= unit:
            value = count / unit
            digits = 1 if value < 10 else 0
            scaled = value * 10**digits
            rounded = (math.ceil(scaled) if up else round(scaled)) / 10**digits
            return f"{rounded:.{digits if rounded != int(rounded) else 0}f}{suffix}"
    return str(math.ceil(count) if up else round(count))


def chunk_size(
    units: int, unit_bytes: int, max_bytes: int, *, unit: str, detail: str, param: str = "max_memory"
) -> int:
    """How many of ``units`` (trajectories, initial states) to predict at once so that their
    ``unit_bytes`` each stay under ``max_bytes``; all of them if they fit. The chunks are then
    evened out: ceil(units / chunks) each, so that the last is padded as little as it can be.

    A UsageError when not even one fits, saying the least ``max_bytes`` that does (``detail``
    says what one ``unit`` holds, for the message).
    """
    if unit_bytes > max_bytes:
        raise UsageError(
            f"{param} {format_bytes(max_bytes)} is less than one {unit} needs ({detail}: about "
            f"{format_bytes(unit_bytes, up=True)}); give at least {format_bytes(unit_bytes, up=True)}",
            param=param,
        )
    fits = max(1, max_bytes // max(unit_bytes, 1))
    if fits >= units:
        return units
    chunks = -(-units // fits)
    return -(-units // chunks)

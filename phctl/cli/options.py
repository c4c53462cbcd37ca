"""Option types the subcommands share, the closed choices, and how library parameters map to flags.

Only typer, the standard library and phctl's JAX-free option classes are imported here, so
that ``phctl --help`` and usage errors answer without importing jax. The closed choices
(``Literal`` types) and the defaults of training's options are read from the library's own
types (``PHNNConfig``, ``TrainOptions``), so that each is written once.
"""

from __future__ import annotations

import dataclasses
import enum
from pathlib import Path
from typing import Annotated, Any

import typer

from .._runtime.numbers import SEED_MAX
from ..errors import UsageError
from ..models import PHNNConfig
from ..training import TrainOptions

StoreOption = Annotated[
    Path | None,
    typer.Option("--store", help="Store directory [default: $PHCTL_STORE, else ./.phctl].", show_default=False),
]
NameOption = Annotated[str | None, typer.Option("--name", help="Also name the new object (a ref in the store).")]
X64Option = Annotated[
    bool,
    typer.Option(
        "--x64",
        help="Compute in float64 (jax_enable_x64): slower, for precision float32 cannot resolve. "
        "Float64 models switch it on by themselves.",
    ),
]
QuietOption = Annotated[bool, typer.Option("--quiet", "-q", help="No progress bar.")]
JsonOption = Annotated[bool, typer.Option("--json", help="One JSON object on stdout instead of a table.")]
MaxMemoryOption = Annotated[
    str,
    typer.Option(
        "--max-memory",
        metavar="BYTES",
        help="The most an ensemble's predictions may hold at once (K, M, G: binary units): the "
        "trajectories are predicted in chunks that fit.",
    ),
]


class FitMethod(enum.StrEnum):
    rk4 = "rk4"
    euler = "euler"


class Against(enum.StrEnum):
    measured = "measured"
    clean = "clean"


class Control(enum.StrEnum):
    none = "none"
    sine = "sine"


def defaults(cls: Any) -> dict[str, Any]:
    """A dataclass's field defaults (the command line's defaults for the options it maps to)."""
    return {f.name: f.default for f in dataclasses.fields(cls) if f.default is not dataclasses.MISSING}


ARCHITECTURE = defaults(PHNNConfig)
TRAINING = defaults(TrainOptions)

# Library parameters whose flag is not "--" + the name with dashes.
_FLAGS = {"learning_rate": "--lr", "subsystems": "--subsystem", "refs": "REF...", "count": "--states"}


def flag(param: str) -> str:
    """The command-line flag of a library parameter: ``batch_size`` -> ``--batch-size``."""
    return _FLAGS.get(param, "--" + param.replace("_", "-"))


def with_flags(message: str, params: tuple[str, ...]) -> str:
    """``message`` with each parameter's first mention written as its flag."""
    import re

    for p in params:
        message = re.sub(rf"(?<![\w-]){re.escape(p)}(?![\w-])", flag(p), message, count=1)
    return message


MAX_SEEDS = 4096  # the most members one --seeds trains


def parse_seeds(text: str) -> tuple[int, ...]:
    """'0-9' or '1,4,7' or '0-3,8' as distinct seeds, in the order given."""
    ranges: list[range] = []
    try:
        for part in text.split(","):
            first, dash, last = part.strip().partition("-")
            lo = int(first)
            hi = int(last) if dash else lo
            if lo < 0 or hi < lo or hi > SEED_MAX:
                raise ValueError
            ranges.append(range(lo, hi + 1))
    except ValueError:
        raise UsageError(f"--seeds takes seeds 0..{SEED_MAX} like '0-9' or '1,4,7', got {text!r}") from None
    count = sum(len(r) for r in ranges)  # counted before any range is expanded: '0-4000000000' is one line
    if count > MAX_SEEDS:
        raise UsageError(f"--seeds {text!r} asks for {count} models; at most {MAX_SEEDS} at once")
    seeds = [s for r in ranges for s in r]
    if len(set(seeds)) != len(seeds):
        raise UsageError(f"--seeds {text!r} names a seed twice")
    return tuple(seeds)


def parse_horizon(text: str) -> tuple[int, int]:
    """'8' as (8, 8); '1:32' as (1, 32): a curriculum growing the horizon from 1 to 32."""
    first, colon, last = text.strip().partition(":")
    try:
        lo, hi = int(first), int(last) if colon else int(first)
    except ValueError:
        raise UsageError(f"--horizon takes K or FIRST:LAST (whole numbers), got {text!r}") from None
    if not 1 <= lo <= hi:
        raise UsageError(f"--horizon takes K >= 1 or FIRST:LAST with 1 <= FIRST <= LAST, got {text!r}")
    return lo, hi


def parse_indices(text: str | None, option: str) -> tuple[int, ...] | None:
    """'2,5' as (2, 5); None stays None."""
    if text is None:
        return None
    try:
        return tuple(int(s) for s in text.split(",") if s.strip())
    except ValueError:
        raise UsageError(f"{option} takes 1-based subsystem indices like '2,5', got {text!r}") from None

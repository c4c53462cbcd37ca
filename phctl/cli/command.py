"""The class of every subcommand: its flags are checked as a whole before it runs.

Two checks that no one subcommand should have to repeat:

- a flag that takes one value, given twice (``--steps 50 --steps 60``, ``--quadratic
  --no-quadratic``), is a usage error instead of the last one silently winning;
- every number a flag carries (every float and whole number click parsed) is checked by
  :mod:`phctl._runtime.numbers`: a float must be finite in the dtype the command computes in
  (float32, float64 under ``--x64``), a seed must be 0..2^32-1 and any other whole number must
  fit an int64.

Both are usage errors (exit 2), one line, before anything is read or JAX is imported.
"""

from __future__ import annotations

import collections
from typing import Any

from typer._click import core
from typer._click import exceptions as click_exceptions
from typer.core import TyperCommand, TyperOption

from .._runtime.numbers import check_number, check_whole


def flag_text(param: core.Parameter) -> str:
    """How a parameter is written: its long flag (``--u-max``), both forms of an on/off flag
    (``--quadratic/--no-quadratic``), or an argument's name."""
    if not isinstance(param, TyperOption):
        return (param.name or "?").upper()
    long = [o for o in param.opts if o.startswith("--")] or list(param.opts)
    return "/".join([long[0], *param.secondary_opts])


class Command(TyperCommand):
    """A subcommand that refuses a repeated flag and any number out of range (see the module)."""

    def parse_args(self, ctx: core.Context, args: list[str]) -> list[str]:
        if not ctx.resilient_parsing:
            _refuse_repeated(self, ctx, list(args))
        return super().parse_args(ctx, args)

    def invoke(self, ctx: core.Context) -> Any:
        _check_numbers(self, ctx)
        return super().invoke(ctx)


def _refuse_repeated(command: core.Command, ctx: core.Context, args: list[str]) -> None:
    parser = command.make_parser(ctx)
    try:
        _, _, order = parser.parse_args(args=args)
    except click_exceptions.UsageError:
        return  # the parse proper reports it, as click words it
    counts = collections.Counter(
        p for p in order if isinstance(p, TyperOption) and not p.multiple and not p.count and not p.is_eager
    )
    for param, n in counts.items():
        if n > 1:
            once = "one of its forms once" if param.secondary_opts else "it once"
            raise click_exceptions.UsageError(f"{flag_text(param)} is given {n} times; give {once}", ctx)


def _check_numbers(command: core.Command, ctx: core.Context) -> None:
    x64 = bool(ctx.params.get("x64"))
    for param in command.params:
        value = ctx.params.get(param.name or "")
        if value is None or isinstance(value, bool):
            continue
        for v in value if isinstance(value, (list, tuple)) else [value]:
            if isinstance(v, float):
                check_number(v, flag_text(param), x64)
            elif isinstance(v, int) and not isinstance(v, bool):
                check_whole(v, flag_text(param), seed=param.name == "seed")

"""phctl import-csv: measurements in a long-format CSV to an HDF5 trajectory file."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from .._runtime.numbers import check_number
from ..errors import UsageError
from .console import ConsoleReporter

CLIP_HELP = (
    "Mark samples at or {side} VALUE as clipped (a 'mask' in OUT.h5: training and rollout metrics leave them "
    "out): VALUE for every state column, or NAME=VALUE[,NAME=VALUE...] for named ones."
)


def _columns(text: str | None, option: str) -> list[str]:
    names = [c.strip() for c in (text or "").split(",") if c.strip()]
    if text is not None and not names:
        raise UsageError(f"{option} takes column names like 'q,p', got {text!r}")
    return names


def _clip(text: str | None, option: str) -> float | dict[str, float] | None:
    """``--clip-above 10`` (every state column) or ``--clip-above h1=10,h2=9.5`` (those columns)."""
    if text is None:
        return None

    def number(cell: str) -> float:
        try:
            value = float(cell)
        except ValueError:
            raise UsageError(
                f"{option} takes a number or NAME=VALUE pairs like 'h2=10', got {text!r}: {cell.strip()!r} is not a number"
            ) from None
        return check_number(value, option, x64=True)

    if "=" not in text:
        return number(text)
    values: dict[str, float] = {}
    for item in text.split(","):
        name, sep, cell = item.partition("=")
        if not sep or not name.strip():
            raise UsageError(f"{option} takes a number or NAME=VALUE pairs like 'h2=10', got {text!r}")
        if name.strip() in values:
            raise UsageError(f"{option} names column {name.strip()!r} twice")
        values[name.strip()] = number(cell)
    return values


def import_csv(
    source: Annotated[Path, typer.Argument(help="The CSV: a header row, then one row per sample.")],
    out: Annotated[Path, typer.Argument(help="The HDF5 file to write (schema version 2: times, lengths).")],
    time: Annotated[str, typer.Option("--time", help="The column of sample times in seconds.")],
    states: Annotated[str, typer.Option("--states", help="State columns, in the model's order: 'q,p'.")],
    controls: Annotated[
        str | None,
        typer.Option(
            "--controls", help="Input columns: 'u'; sample k's values act until sample k+1.", show_default=False
        ),
    ] = None,
    trajectory: Annotated[
        str | None,
        typer.Option(
            "--trajectory", help="The column telling trajectories apart (default: the file is one trajectory)."
        ),
    ] = None,
    clip_above: Annotated[
        str | None,
        typer.Option("--clip-above", metavar="VALUE|NAME=VALUE,...", help=CLIP_HELP.format(side="above")),
    ] = None,
    clip_below: Annotated[
        str | None,
        typer.Option("--clip-below", metavar="VALUE|NAME=VALUE,...", help=CLIP_HELP.format(side="below")),
    ] = None,
) -> None:
    """Import measurements: one row per sample, times strictly increasing within each trajectory."""
    from .. import workflows

    workflows.import_csv(
        source,
        out,
        time=time,
        states=_columns(states, "--states"),
        controls=_columns(controls, "--controls"),
        trajectory=trajectory,
        clip_above=_clip(clip_above, "--clip-above"),
        clip_below=_clip(clip_below, "--clip-below"),
        report=ConsoleReporter(),
    )

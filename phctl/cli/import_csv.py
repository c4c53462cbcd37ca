"""phctl import-csv: measurements in a long-format CSV to an HDF5 trajectory file."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from ..errors import UsageError
from .console import ConsoleReporter


def _columns(text: str | None, option: str) -> list[str]:
    names = [c.strip() for c in (text or "").split(",") if c.strip()]
    if text is not None and not names:
        raise UsageError(f"{option} takes column names like 'q,p', got {text!r}")
    return names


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
        report=ConsoleReporter(),
    )

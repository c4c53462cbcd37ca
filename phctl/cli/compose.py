"""phctl compose: join stored submodels through a known composition matrix C."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from .console import ConsoleReporter, emit
from .options import NameOption, StoreOption


def compose(
    refs: Annotated[list[str] | None, typer.Argument(help="Submodels, in the order of the composite state.")] = None,
    coupling: Annotated[
        Path | None,
        typer.Option(
            "--coupling",
            help="Composition matrix C: dense .npy or sparse .npz; skew-symmetric, zero diagonal blocks.",
        ),
    ] = None,
    spec: Annotated[
        Path | None, typer.Option("--spec", help="A system file (TOML) listing models with counts and the coupling.")
    ] = None,
    data: Annotated[
        Path | None, typer.Option("--data", help="Composite data to check which inputs are driven.")
    ] = None,
    name: NameOption = None,
    store: StoreOption = None,
    x64: Annotated[
        bool,
        typer.Option(
            "--x64",
            help="Accepted for uniform pipelines: a composite has no dtype of its "
            "own (it computes in float64 when a submodel is float64, or under --x64).",
        ),
    ] = False,
) -> None:
    """Compose submodels with a known C; the last stdout line is the composite's hash."""
    from .. import workflows

    result = workflows.compose(
        refs, coupling, spec=spec, data=data, name=name, store=store, x64=x64, report=ConsoleReporter()
    )
    emit(result.hash)

"""phctl calibrate: fit an ensemble's 90% band on its part's held-out data."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from .console import ConsoleReporter, emit
from .options import NameOption, StoreOption, X64Option


def calibrate(
    ref: Annotated[str, typer.Argument(help="An ensemble of submodels (train --seeds): name, hash or prefix.")],
    data: Annotated[
        Path,
        typer.Option("--data", help="Held-out trajectories of the part the members learned (never a composite's)."),
    ],
    name: NameOption = None,
    store: StoreOption = None,
    x64: X64Option = False,
) -> None:
    """Calibrate an ensemble's band on its part's held-out data; the last stdout line is the calibrated
    ensemble's hash (REF's name moves to it, unless --name is given)."""
    from .. import workflows

    result = workflows.calibrate(ref, data, name=name, store=store, x64=x64, report=ConsoleReporter())
    emit(result.hash)

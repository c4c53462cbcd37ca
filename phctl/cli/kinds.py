"""phctl kinds: the kinds of parts phctl can simulate, and train as parts of that kind."""

from __future__ import annotations

from typing import Annotated

import typer

from .console import emit, stdout_console


def kinds(
    json_output: Annotated[bool, typer.Option("--json", help="One JSON object per kind (JSON lines).")] = False,
) -> None:
    """List the kinds of parts: parameters with defaults, coordinates (and as velocities), inputs."""
    import json

    from ..systems import kinds_table

    rows = kinds_table()
    if json_output:
        for row in rows:
            emit(json.dumps(row))
        return
    from rich.table import Table

    table = Table(title="kinds of parts (phctl simulate -s KIND:p=v,...; phctl train --structure-of KIND)")
    for column in ("kind", "parameters (default)", "coordinates", "with --velocities", "inputs"):
        table.add_column(column)
    for row in rows:
        params = ", ".join(
            f"{p['name']}={p['default']}" if p["default"] is not None else f"{p['name']} (required)"
            for p in row["parameters"]
        )
        velocities = ", ".join(row["velocity_coordinates"] or []) or "-"
        table.add_row(row["kind"], params, ", ".join(row["coordinates"]), velocities, ", ".join(row["inputs"]) or "-")
    stdout_console().print(table)

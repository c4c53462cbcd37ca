"""phctl estimate: how far to trust a composite ensemble, before any data of its system."""

from __future__ import annotations

from typing import Annotated

import typer

from .console import ConsoleReporter, emit, stdout_console
from .options import JsonOption, MaxMemoryOption, StoreOption, X64Option


def estimate(
    ref: Annotated[str, typer.Argument(help="A composite ensemble (compose or fit-coupling of part ensembles).")],
    steps: Annotated[int, typer.Option("--steps", help="The rollout horizon, in the parts' time steps.")] = 500,
    states: Annotated[
        int, typer.Option("--states", help="How many initial states to draw from the parts' data.")
    ] = 256,
    seed: Annotated[int, typer.Option(help="Seed of the draw.")] = 0,
    max_memory: MaxMemoryOption = "2G",
    json_output: JsonOption = False,
    store: StoreOption = None,
    x64: X64Option = False,
) -> None:
    """Expected one-step and rollout errors of a composite ensemble, from its parts alone."""
    import json

    from .._runtime.memory import parse_bytes

    max_bytes = parse_bytes(max_memory)  # refused before JAX is imported

    from .. import workflows

    result = workflows.estimate(
        ref, steps=steps, count=states, seed=seed, max_memory=max_bytes, store=store, x64=x64, report=ConsoleReporter()
    )
    figures = {
        "one_step_error": result.one_step_error,
        "rollout_error": result.rollout_error,
        "steps": result.steps,
        "spread": result.spread,
        "states": result.states,
    }
    if json_output:
        emit(json.dumps({"model": result.hash, **figures}))
        return
    from rich.table import Table

    table = Table(title=f"estimate for ensemble {result.hash[:12]}, from its parts alone")
    table.add_column("figure")
    table.add_column("value", justify="right")
    table.add_row("expected one-step error (mean ||x^_{t+1} - x_{t+1}||)", f"{result.one_step_error:.4g}")
    table.add_row(f"expected rollout error over {result.steps} steps", f"{result.rollout_error:.4g}")
    table.add_row("members' spread over the rollouts", f"{result.spread:.4g}")
    table.add_row("initial states drawn", str(result.states))
    stdout_console().print(table)

"""phctl rollout: predict whole trajectories and report the metrics."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from .console import ConsoleReporter, emit, stdout_console
from .options import Against, JsonOption, MaxMemoryOption, StoreOption, X64Option

_ROWS = [
    ("one_step_error", "one-step error (mean ||x^_{t+1} - x_{t+1}||)"),
    ("identity_one_step_error", "  same, for the predictor x_{t+1} = x_t"),
    ("rollout_error", "rollout error (mean ||x^_t - x_t||, t = 1..T)"),
    ("mean_state_norm", "  mean ||x_t|| of the true states"),
    ("max_power_violation", "max power violation (dH/dt - y^T u; <= 0 up to rounding is passive)"),
]

_ENSEMBLE_ROWS = [
    ("median_member_rollout_error", "median member's rollout error"),
    ("spread", "spread (mean std across members)"),
    ("coverage_90", "share of true states inside the 90% band"),
    ("coverage_90_uncalibrated", "  same, before calibration"),
]


def rollout(
    ref: Annotated[str, typer.Argument(help="A model: name, hash or hash prefix.")],
    data: Annotated[Path, typer.Option("--data", help="Trajectories to predict (their initial states and controls).")],
    out: Annotated[
        Path | None, typer.Option("--out", help="Write predicted trajectories here (HDF5, same schema).")
    ] = None,
    json_output: JsonOption = False,
    plot: Annotated[
        Path | None,
        typer.Option(
            "--plot",
            help="Draw predicted against true states over time (.png, .pdf or .svg; needs matplotlib: phctl[plot]).",
        ),
    ] = None,
    plot_trajectory: Annotated[
        int | None,
        typer.Option(
            "--plot-trajectory", help="Which trajectory --plot draws (0-based index into the file) [default: 0]."
        ),
    ] = None,
    against: Annotated[
        Against,
        typer.Option(
            help="Score against the measured states, or the clean ones of data simulated with --noise "
            "(predicting from the clean initial states)."
        ),
    ] = Against.measured,
    members: Annotated[
        bool,
        typer.Option(
            "--members", help="For an ensemble: also write every member's prediction to --out (member_states)."
        ),
    ] = False,
    max_memory: MaxMemoryOption = "2G",
    store: StoreOption = None,
    x64: X64Option = False,
    devices: Annotated[
        str | None,
        typer.Option(
            help="Share the trajectories out over N devices (or 'all'); on a CPU-only host the cores become devices."
        ),
    ] = None,
) -> None:
    """Roll a model out from each initial state under the dataset's controls.

    An ensemble is rolled out by every member in one program: the errors are the ensemble mean's,
    with each member's, the spread and the coverage of the members' 90% band."""
    import json

    from .._runtime.memory import parse_bytes

    max_bytes = parse_bytes(max_memory)  # refused before JAX is imported

    from .. import workflows
    from ..io.hdf5 import prefetch_trajectories

    prefetch_trajectories(data)  # read while JAX imports

    result = workflows.rollout(
        ref,
        data,
        out=out,
        plot=plot,
        plot_trajectory=plot_trajectory,
        devices=devices,
        against=against.value,
        members=members,
        max_memory=max_bytes,
        store=store,
        x64=x64,
        report=ConsoleReporter(),
    )
    metrics = result.metrics
    if json_output:
        extra = {} if result.coordinates is None else {"coordinates": result.coordinates}
        emit(json.dumps({"model": result.hash, "data": str(data), **metrics, **extra}))
        return
    from rich.table import Table

    table = Table(title=f"{result.kind} {result.hash[:12]} on {data}")
    table.add_column("metric")
    table.add_column("value", justify="right")
    for key, label in _ROWS:
        if key in metrics:  # a model with hidden coordinates has no one-step error (nor its share)
            table.add_row(label, f"{metrics[key]:.4g}")
    if "one_step_share" in metrics:
        table.add_row(
            "one-step error / identity predictor's (each coordinate over its spread: any units)",
            f"{metrics['one_step_share']:.3%}",
        )
    if "simulation_rms" in metrics:
        table.add_row(
            "simulation RMS per measured coordinate", ", ".join(f"{v:.4g}" for v in metrics["simulation_rms"])
        )
        table.add_row("samples that estimated each hidden start", str(metrics["hidden_start_samples"]))
    table.add_row(
        "rollout error / the true states' spread (each coordinate over its spread: any units)",
        f"{metrics['rollout_share']:.3%}",
    )
    if "masked_samples" in metrics:
        table.add_row("masked samples left out (states with a masked coordinate)", str(metrics["masked_samples"]))
    if result.kind == "ensemble":
        for key, label in _ENSEMBLE_ROWS:
            if key in metrics:
                table.add_row(label, f"{metrics[key]:.4g}")
        table.add_row("members", str(len(metrics["members"])))
    stdout_console().print(table)

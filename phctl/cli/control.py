"""phctl control: drive a true plant through a learned model, and report the closed loop."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from ..workflows import ControllerKind, Optimiser
from .console import ConsoleReporter, emit, stdout_console
from .options import JsonOption, StoreOption, X64Option

_ROWS = [
    ("cost", "closed-loop cost (sum of Q-weighted errors^2 + r |u|^2)"),
    ("final_error", "distance to the target at the end"),
    ("time_in_band", "seconds within the tolerance of the target"),
    ("bound_violations", "inputs beyond --u-max"),
    ("max_abs_input", "largest |u|"),
    ("step_seconds", "compute per control step, s (median, compiled)"),
    ("first_step_seconds", "  the first step, with compilation"),
    ("plant_energy_start", "plant energy at the start"),
    ("plant_energy_end", "  at the end"),
]


def control(
    ref: Annotated[
        str | None, typer.Argument(help="The model: a submodel, composite or ensemble (leave out with --oracle).")
    ] = None,
    spec: Annotated[Path | None, typer.Option("--spec", help="The plant: a system file, as simulate takes it.")] = None,
    subsystem: Annotated[
        list[str] | None, typer.Option("--subsystem", "-s", help="The plant's subsystems, as simulate takes them.")
    ] = None,
    coupling: Annotated[Path | None, typer.Option(help="The plant's C (.npy or .npz), for several subsystems.")] = None,
    oracle: Annotated[bool, typer.Option("--oracle", help="Plan through the plant itself: the baseline.")] = False,
    target: Annotated[
        list[str] | None,
        typer.Option("--target", help="COORD=VALUE, repeated: a coordinate's name (arm.theta), index, or * for all."),
    ] = None,
    drive: Annotated[
        list[str] | None,
        typer.Option(
            "--drive", help="An input the controller may use (motor.voltage, or its index), repeated [default: all]."
        ),
    ] = None,
    u_max: Annotated[float | None, typer.Option("--u-max", help="Bound every input: |u_i| <= U, exactly.")] = None,
    input_weight: Annotated[float, typer.Option(help="r, the cost of |u|^2 per sample.")] = 1e-3,
    controller: Annotated[
        ControllerKind, typer.Option(help="mpc (receding horizon) or damping (u = -K G^T grad H).")
    ] = "mpc",
    horizon: Annotated[int, typer.Option(help="MPC's horizon, in samples.")] = 30,
    iterations: Annotated[int, typer.Option(help="MPC optimiser iterations per sample.")] = 20,
    optimiser: Annotated[Optimiser, typer.Option(help="MPC's optimiser: adam or lbfgs (optax's).")] = "adam",
    gain: Annotated[float, typer.Option(help="Damping injection's K.")] = 1.0,
    steps: Annotated[int, typer.Option(help="Samples to run.")] = 500,
    dt: Annotated[
        float | None, typer.Option(help="Sample period, s [default: the model's training data's, else 0.01].")
    ] = None,
    x0: Annotated[str | None, typer.Option("--x0", help="One initial state, comma-separated (n values).")] = None,
    trajectories: Annotated[int, typer.Option(help="Without --x0: initial states drawn as simulate draws them.")] = 1,
    x0_range: Annotated[float, typer.Option(help="Without --x0: initial states uniform in [-r, r]^n.")] = 1.0,
    seed: Annotated[int, typer.Option(help="Seed of the drawn initial states.")] = 0,
    tolerance: Annotated[float, typer.Option(help="The band around the target for time_in_band.")] = 0.02,
    out: Annotated[Path | None, typer.Option("--out", help="Write the closed-loop trajectories (HDF5).")] = None,
    plot: Annotated[Path | None, typer.Option("--plot", help="Draw states and inputs (.png, .pdf, .svg).")] = None,
    json_output: JsonOption = False,
    store: StoreOption = None,
    x64: X64Option = False,
) -> None:
    """Compute inputs from a model against a true plant simulated in the loop; report the closed loop."""
    import json

    from .. import workflows
    from .._runtime.numbers import parse_numbers

    start = None if x0 is None else parse_numbers(x0, "--x0", x64)
    result = workflows.control(
        ref,
        spec=spec,
        subsystems=subsystem,
        coupling=coupling,
        oracle=oracle,
        target=target or [],
        drive=drive or [],
        input_weight=input_weight,
        u_max=u_max,
        controller=workflows.Controller(controller, horizon, iterations, optimiser, gain),
        run=workflows.Run(steps, dt, start, trajectories, x0_range, seed, tolerance),
        out=out,
        plot=plot,
        store=store,
        x64=x64,
        report=ConsoleReporter(),
    )
    if json_output:
        emit(json.dumps({"model": result.model, "oracle": oracle, **result.metrics}))
        return
    from rich.table import Table

    who = "the plant itself (oracle)" if result.model is None else f"model {result.model[:12]}"
    table = Table(title=f"{result.metrics['controller']} through {who}")
    table.add_column("figure")
    table.add_column("value", justify="right")
    for key, label in _ROWS:
        table.add_row(label, f"{result.metrics[key]:.4g}")
    stdout_console().print(table)

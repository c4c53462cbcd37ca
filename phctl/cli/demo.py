"""phctl demo: the paper's whole experiment on the bundled sample data."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from .console import ConsoleReporter, stdout_console
from .options import StoreOption


def demo(
    data_dir: Annotated[
        Path | None, typer.Option(help="Directory with the sample files [default: ./sample_data].")
    ] = None,
    steps: Annotated[int, typer.Option(help="Training steps per submodel (the paper's: 20000).")] = 20_000,
    transitions: Annotated[int, typer.Option(help="Composite transitions to fit C from.")] = 4,
    seed: Annotated[int, typer.Option(help="Seed of training and of the transitions drawn.")] = 0,
    store: StoreOption = None,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress bars.")] = False,
) -> None:
    """Train both submodels, compose with the known C, fit C from 4 transitions, roll out."""
    from rich.table import Table

    from .. import workflows

    result = workflows.demo(
        data_dir, steps=steps, transitions=transitions, seed=seed, store=store, report=ConsoleReporter(quiet)
    )
    t = Table(title="phctl demo: the paper's experiment (Neary & Topcu 2023) on sample_data/")
    for c in ("model", "one-step", "vs identity", "rollout", "max dH/dt-y.u"):
        t.add_column(c, justify="right" if c != "model" else "left", no_wrap=True)
    for label, _data_name, m in result.rows:
        t.add_row(
            label,
            f"{m['one_step_error']:.3g}",
            f"{m['one_step_error'] / m['identity_one_step_error']:.2%}",
            f"{m['rollout_error']:.3g}",
            f"{m['max_power_violation']:.2g}",
        )
    out = stdout_console()
    out.print(t)
    out.print(
        "test data: smd1_test.h5, smd2_test.h5, composite_test.h5 (20 trajectories of 500 steps each)\n"
        "one-step / rollout: mean Euclidean error of one RK4 step / of the whole predicted trajectory; "
        "vs identity: one-step error relative to predicting x[t+1] = x[t]; "
        "max dH/dt-y.u <= 0 (up to float32 rounding, ~1e-9): the model is passive",
        markup=False,
    )
    out.print(f"fitted C: largest entry-wise error against the true C {result.coupling_error:.2e}")
    out.print("models are named demo-smd1, demo-smd2, demo-known-C, demo-fitted-C (see 'phctl store ls')")

"""phctl fit-coupling: learn the composition term from a few composite transitions."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from .console import ConsoleReporter, emit
from .options import FitMethod, NameOption, QuietOption, StoreOption, X64Option


def fit_coupling(
    data: Annotated[Path, typer.Option("--data", help="Composite trajectories to draw transitions from.")],
    refs: Annotated[
        list[str] | None, typer.Argument(help="Submodels, in the order of the composite state.", show_default=False)
    ] = None,
    transitions: Annotated[
        int | None,
        typer.Option(
            help="Transitions drawn uniformly from all trajectories [default: 4; all with --state-dependent]."
        ),
    ] = None,
    seed: Annotated[int, typer.Option(help="Seed of the draw (and of the network with --state-dependent).")] = 0,
    horizon: Annotated[
        int,
        typer.Option(
            help="Draw windows of K steps instead of transitions (--transitions counts windows): least squares on "
            "every transition in them, then Gauss-Newton on the K-step rollout (for noisy data); with "
            "--state-dependent, C_phi(x) learns on the K-step loss."
        ),
    ] = 1,
    spec: Annotated[
        Path | None,
        typer.Option(
            "--spec",
            help='A system file of named parts instead of REF...: only its gain = "fit" connections are fitted.',
        ),
    ] = None,
    out: Annotated[
        Path | None, typer.Option("--out", help="Write the learned constant C here (.npy or sparse .npz).")
    ] = None,
    mask: Annotated[
        Path | None, typer.Option(help="k x k 0/1 matrix (.npy): which subsystem pairs may couple.")
    ] = None,
    chain: Annotated[bool, typer.Option("--chain", help="Only neighbours i, i+1 may couple.")] = False,
    method: Annotated[
        FitMethod,
        typer.Option(
            help="rk4: least squares refined by Gauss-Newton on the RK4 step; euler: the paper's least squares alone."
        ),
    ] = FitMethod.rk4,
    state_dependent: Annotated[
        bool,
        typer.Option(
            "--state-dependent",
            help="Learn C_phi(x), an MLP of the composite state, by gradient descent with the submodels frozen.",
        ),
    ] = False,
    steps: Annotated[int, typer.Option(help="Adam steps for --state-dependent.")] = 5000,
    lr: Annotated[float, typer.Option("--lr", help="Peak learning rate for --state-dependent (cosine decay).")] = 1e-3,
    width: Annotated[int, typer.Option(help="Hidden units of C_phi's MLP.")] = 32,
    depth: Annotated[int, typer.Option(help="Hidden layers of C_phi's MLP.")] = 2,
    name: NameOption = None,
    store: StoreOption = None,
    quiet: QuietOption = False,
    x64: X64Option = False,
) -> None:
    """Fit the composition term (paper 5.2); stores the composite, last stdout line its hash."""
    from .. import workflows
    from ..io.hdf5 import prefetch_trajectories

    prefetch_trajectories(data)  # read while JAX imports
    term = (
        workflows.StateDependent(steps=steps, learning_rate=lr, width=width, depth=depth) if state_dependent else None
    )
    result = workflows.fit_coupling(
        refs,
        data,
        spec=spec,
        transitions=transitions,
        seed=seed,
        mask=mask,
        chain=chain,
        method=method.value,
        state_dependent=term,
        out=out,
        name=name,
        store=store,
        x64=x64,
        horizon=horizon,
        report=ConsoleReporter(quiet),
    )
    emit(result.hash)

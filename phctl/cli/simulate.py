"""phctl simulate: trajectories of a true (composite) system, into an HDF5 file."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from .console import ConsoleReporter
from .options import Control, parse_indices


def simulate(
    out: Annotated[Path, typer.Argument(help="Output HDF5 file.")],
    subsystem: Annotated[
        list[str] | None,
        typer.Option(
            "--subsystem",
            "-s",
            help="KIND:param=value,... e.g. 'spring-mass-damper:m=1,k=1.2,b=1.7'; "
            "prefix 'N*' for N copies. Repeat for a composite.",
        ),
    ] = None,
    spec: Annotated[
        Path | None,
        typer.Option("--spec", help="A system file (TOML) listing subsystems with counts and the coupling."),
    ] = None,
    coupling: Annotated[
        Path | None, typer.Option(help="Composition matrix C (.npy), needed for several subsystems.")
    ] = None,
    trajectories: Annotated[int, typer.Option(help="Number of trajectories N.")] = 100,
    steps: Annotated[int, typer.Option(help="Steps per trajectory T.")] = 500,
    dt: Annotated[float, typer.Option(help="Time step in seconds.")] = 0.01,
    control: Annotated[
        Control, typer.Option(help="none, or sine: u = A sin(w t + phi), A~U(0,1), w~U(0.5,3), phi~U(0,2pi).")
    ] = Control.none,
    control_on: Annotated[
        str | None, typer.Option(help="1-based subsystems whose inputs are driven, e.g. '2,5' [default: all].")
    ] = None,
    x0_range: Annotated[float, typer.Option(help="Initial states uniform in [-r, r]^n.")] = 1.0,
    seed: Annotated[int, typer.Option(help="Seed of initial states and control parameters.")] = 0,
    noise: Annotated[
        float,
        typer.Option(
            help="Std of Gaussian measurement noise on the written states (not the dynamics); "
            "the clean states are kept in 'states_clean'."
        ),
    ] = 0.0,
    velocities: Annotated[
        bool,
        typer.Option(
            "--velocities",
            help="Write each part's momenta as the velocities a sensor measures, v = p / m (for "
            "'phctl train --velocities'); every part with momenta needs masses (see 'phctl kinds').",
        ),
    ] = False,
    x64: Annotated[
        bool,
        typer.Option(
            "--x64",
            help="Simulate computes and writes float64 either way; --x64 also lets the system's numbers "
            "(parameters, gains, C) exceed float32's range and holds C in float64.",
        ),
    ] = False,
) -> None:
    """Simulate a true system with RK4 (in float64) and write the trajectories."""
    from .. import workflows

    excitation = workflows.Excitation(
        trajectories=trajectories,
        steps=steps,
        dt=dt,
        control=control.value,
        control_on=parse_indices(control_on, "--control-on"),
        x0_range=x0_range,
        seed=seed,
        noise=noise,
    )
    workflows.simulate(
        out,
        subsystem,
        coupling,
        spec=spec,
        excitation=excitation,
        velocities=velocities,
        x64=x64,
        report=ConsoleReporter(),
    )

"""phctl simulate: trajectories of a true (composite) system, into an HDF5 file."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from ..errors import InvalidInputError
from .common import check_output_path, load_coupling, note


def _parse_control_on(text: str | None, k: int) -> list[int]:
    if text is None:
        return list(range(k))
    try:
        idx = [int(s) for s in text.split(",") if s.strip()]
    except ValueError:
        raise InvalidInputError(f"--control-on takes 1-based subsystem indices like '2,5', got {text!r}") from None
    bad = [i for i in idx if not 1 <= i <= k]
    if bad:
        raise InvalidInputError(f"--control-on index {bad[0]} is out of range: there are {k} subsystem(s)")
    return sorted({i - 1 for i in idx})


def _expand(specs: list[str]) -> list[str]:
    """'9*spring-mass-damper:...' stands for nine copies."""
    out = []
    for spec in specs:
        count, star, rest = spec.partition("*")
        if star and count.strip().isdigit():
            if int(count) < 1:
                raise InvalidInputError(f"repeat count in {spec!r} must be >= 1")
            out.extend([rest] * int(count))
        else:
            out.append(spec)
    return out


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
        str, typer.Option(help="none, or sine: u = A sin(w t + phi), A~U(0,1), w~U(0.5,3), phi~U(0,2pi).")
    ] = "none",
    control_on: Annotated[
        str | None, typer.Option(help="1-based subsystems whose inputs are driven, e.g. '2,5' [default: all].")
    ] = None,
    x0_range: Annotated[float, typer.Option(help="Initial states uniform in [-r, r]^n.")] = 1.0,
    seed: Annotated[int, typer.Option(help="Seed of initial states and control parameters.")] = 0,
    x64: Annotated[
        bool, typer.Option("--x64", help="Accepted for uniform pipelines: simulate always computes and writes float64.")
    ] = False,
) -> None:
    """Simulate a true system with RK4 (in float64) and write the trajectories."""
    from .common import resolve_spec

    subsystem, coupling = resolve_spec(spec, subsystem, coupling, "spec")
    specs = _expand(subsystem)
    if trajectories < 1 or steps < 1:
        raise InvalidInputError("--trajectories and --steps must be >= 1")
    if not (dt > 0 and dt < float("inf")):
        raise InvalidInputError(f"--dt must be a finite number > 0, got {dt}")
    if not x0_range >= 0:
        raise InvalidInputError(f"--x0-range must be >= 0, got {x0_range}")
    if control not in ("none", "sine"):
        raise InvalidInputError(f"--control must be 'none' or 'sine', got {control!r}")
    if len(specs) > 1 and coupling is None:
        raise InvalidInputError(f"{len(specs)} subsystems need --coupling C.npy (see 'phctl chain-coupling')")
    check_output_path(out)

    import numpy as np

    from ..simulation import simulate_system, sine_controls
    from ..systems import Composite, check_coupling, describe_system, parse_subsystem

    systems = [parse_subsystem(s) for s in specs]
    if len(systems) == 1 and coupling is None:
        system = systems[0]
    else:
        C = load_coupling(coupling) if isinstance(coupling, Path) else coupling
        check_coupling(C, tuple(s.state_dim for s in systems))
        system = Composite(systems, C)
    on = _parse_control_on(control_on, len(systems))
    rng = np.random.default_rng(seed)
    x0 = rng.uniform(-x0_range, x0_range, (trajectories, system.state_dim))
    cdims = [s.control_dim for s in systems]
    if control == "sine":
        offsets = np.concatenate([[0], np.cumsum(cdims)]).astype(int)
        channels = [c for i in on for c in range(offsets[i], offsets[i + 1])]
        u = sine_controls(rng, trajectories, steps, dt, sum(cdims), channels)
    else:
        u = np.zeros((trajectories, steps, sum(cdims)))
    data = simulate_system(system, x0, u, dt)

    from ..io.hdf5 import write_trajectories

    write_trajectories(
        out, data, system=describe_system(system), subsystem_state_dims=[s.state_dim for s in systems], seed=seed
    )
    note(f"wrote {out}: {trajectories} trajectories x {steps} steps of a {system.state_dim}-dimensional system")

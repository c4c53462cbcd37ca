"""phctl rollout: predict whole trajectories and report the metrics."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from .common import StoreOption, X64Option, check_output_path, emit, warn

_ROWS = [
    ("one_step_error", "one-step error (mean ||x^_{t+1} - x_{t+1}||)"),
    ("identity_one_step_error", "  same, for the predictor x_{t+1} = x_t"),
    ("rollout_error", "rollout error (mean ||x^_t - x_t||, t = 1..T)"),
    ("mean_state_norm", "  mean ||x_t|| of the true states"),
    ("max_power_violation", "max power violation (dH/dt - y^T u; <= 0 up to rounding is passive)"),
]


def rollout(
    ref: Annotated[str, typer.Argument(help="A model: name, hash or hash prefix.")],
    data: Annotated[Path, typer.Option("--data", help="Trajectories to predict (their initial states and controls).")],
    out: Annotated[
        Path | None, typer.Option("--out", help="Write predicted trajectories here (HDF5, same schema).")
    ] = None,
    json_output: Annotated[bool, typer.Option("--json", help="One JSON object on stdout instead of a table.")] = False,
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
    store: StoreOption = None,
    x64: X64Option = False,
    devices: Annotated[
        str | None,
        typer.Option(
            help="Share the trajectories out over N devices (or 'all'); on a CPU-only host the cores become devices."
        ),
    ] = None,
) -> None:
    """Roll a model out from each initial state under the dataset's controls."""
    import json

    digest, header, metrics = run_rollout(
        ref, data, out=out, plot=plot, plot_trajectory=plot_trajectory, store=store, x64=x64, devices=devices
    )
    result = {"model": digest, "data": str(data), **metrics}
    if json_output:
        emit(json.dumps(result))
        return
    from rich.table import Table

    from .common import stdout_console

    table = Table(title=f"{header['kind']} {digest[:12]} on {data}")
    table.add_column("metric")
    table.add_column("value", justify="right")
    for key, label in _ROWS:
        table.add_row(label, f"{metrics[key]:.4g}")
    ratio = metrics["one_step_error"] / max(metrics["identity_one_step_error"], 1e-300)
    table.add_row("one-step error / identity predictor's", f"{ratio:.3%}")
    stdout_console().print(table)


def run_rollout(ref, data, *, out=None, plot=None, plot_trajectory=None, store=None, x64=False, devices=None):
    """Predict, check, optionally write (and plot); returns (hash, object header, metrics)."""
    check_output_path(out)
    if plot is None and plot_trajectory is not None:
        from ..errors import InvalidInputError

        raise InvalidInputError("--plot-trajectory needs --plot FILE")
    if plot is not None:
        from ..plot import PLOT_SUFFIXES, pyplot

        check_output_path(plot, PLOT_SUFFIXES)
        pyplot()  # refuse now, before any work, if matplotlib is missing
    from ..io.hdf5 import read_trajectories
    from ..parallel import request_devices
    from .common import compute_precision, open_store

    request_devices(devices)  # before JAX computes anything
    traj = read_trajectories(data)  # first: a bad file is refused before any model is loaded
    st = open_store(store)
    digest = st.resolve(ref)
    with compute_precision(x64, st, [digest]) as wide:
        return _rollout(st, digest, traj, data, out, plot, plot_trajectory, wide, devices)


def _rollout(st, digest, traj, data, out, plot, plot_trajectory, x64, devices):
    import numpy as np

    from ..errors import NumericalError
    from ..io.models import read_header
    from ..metrics import evaluate
    from ..systems import Composite
    from .common import as_compute_dtype, check_data_matches, driven_subsystems, input_warning, resolve_models

    (digest,), (model,) = resolve_models(st, [digest])
    check_data_matches(model, traj, data)
    k_plot = 0 if plot_trajectory is None else plot_trajectory
    if plot is not None and not 0 <= k_plot < traj.num_trajectories:
        from ..errors import InvalidInputError

        raise InvalidInputError(
            f"--plot-trajectory {k_plot} is out of range: {data} holds "
            f"{traj.num_trajectories} trajectories (0..{traj.num_trajectories - 1})"
        )
    header = read_header(st, digest)
    subs = header["submodels"] if header["kind"] == "composite" else [digest]
    cdims = tuple(m.control_dim for m in model.subsystems) if isinstance(model, Composite) else (model.control_dim,)
    message = input_warning(st, subs, driven_subsystems(traj, cdims))
    if message:
        warn(message)
    states, controls = as_compute_dtype(traj.states, traj.controls_or_zeros(model.control_dim), x64=x64)
    from ..parallel import device_mesh

    metrics, predicted = evaluate(model, states, controls, traj.dt, mesh=device_mesh(devices))
    predicted = np.asarray(predicted, np.float64)
    if not np.all(np.isfinite(predicted)):
        raise NumericalError("the predicted trajectories reach NaN or inf: the model is unstable on these data")
    if out is not None:
        from ..data import Trajectories
        from ..io.hdf5 import write_trajectories

        dims = traj.meta.get("subsystem_state_dims") or [model.state_dim]
        write_trajectories(
            out,
            Trajectories(predicted, traj.controls, traj.dt),
            system={"kind": "phctl-model", "hash": digest},
            subsystem_state_dims=list(dims),
        )
    if plot is not None:
        from ..plot import plot_rollout

        groups = list(model.state_dims) if isinstance(model, Composite) else None
        plot_rollout(
            plot,
            traj.states[k_plot],
            predicted[k_plot],
            traj.dt,
            groups=groups,
            title=f"{header['kind']} {digest[:12]} on {Path(data).name}, trajectory {k_plot}: "
            "true (black) and predicted (dashed)",
        )
    return digest, header, metrics

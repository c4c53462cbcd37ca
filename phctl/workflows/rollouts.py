"""Roll a stored model out from each initial state under the data's controls, and score it."""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import numpy as np

from .._runtime.parallel import device_mesh, request_devices
from .._runtime.precision import as_compute_dtype
from ..data import Trajectories
from ..errors import InvalidInputError, NumericalError
from ..io.hdf5 import read_trajectories, write_trajectories
from ..io.models import load_models, read_header
from ..io.store import StorePath, open_store
from ..metrics import evaluate
from ..report import QUIET, Reporter
from ..systems import Composite
from .common import check_data_matches, check_output_path, driven_subsystems, models_precision, warn_idle_inputs


@dataclasses.dataclass(frozen=True)
class RolloutResult:
    hash: str
    kind: str  # "phnn" or "composite"
    metrics: dict[str, float]  # one_step_error, identity_one_step_error, rollout_error, mean_state_norm, ...
    predicted: np.ndarray  # [N, T+1, n], float64
    coordinates: list[str] | None = None  # part.coordinate, for a composite of named parts


def rollout(
    ref: str,
    data: str | os.PathLike,
    *,
    out: str | os.PathLike | None = None,
    plot: str | os.PathLike | None = None,
    plot_trajectory: int | None = None,
    devices: int | str | None = None,
    against: str = "measured",
    store: StorePath = None,
    x64: bool = False,
    report: Reporter = QUIET,
) -> RolloutResult:
    """Predict every trajectory of ``data`` from its initial state and controls; score the prediction.

    Arguments:
        ref: the model (name, hash or prefix).
        data: trajectories to predict (HDF5).
        out: write the predicted trajectories here (HDF5, the same schema).
        plot: draw predicted against true states of one trajectory (.png, .pdf, .svg;
            needs matplotlib); ``plot_trajectory`` picks it (0-based, default 0).
        devices: share the trajectories out over this many devices (or "all").
        against: "measured" (the data's states) or "clean": predict from and score against
            the noise-free ``states_clean`` of data simulated with noise.

    Returns:
        A :class:`RolloutResult`.
    """
    check_output_path(out)
    if plot is None and plot_trajectory is not None:
        raise InvalidInputError("plot_trajectory needs plot FILE", param=("plot_trajectory", "plot"))
    if plot is not None:
        from ..io.plot import PLOT_SUFFIXES, pyplot

        check_output_path(plot, PLOT_SUFFIXES)
        pyplot()  # refuse now, before any work, if matplotlib is missing
    request_devices(devices)  # before JAX computes anything
    if against not in ("measured", "clean"):
        raise InvalidInputError(f"against must be 'measured' or 'clean', got {against!r}", param="against")
    traj = read_trajectories(data)  # first: a bad file is refused before any model is loaded
    if against == "clean":
        try:
            traj = traj.against_clean()
        except InvalidInputError as e:
            raise InvalidInputError(f"{data}: {e}; score against the measured states") from None
    st = open_store(store)
    digest = st.resolve(ref)
    with models_precision(x64, st, [digest], report) as wide:
        (digest,), (model,) = load_models(st, [digest])
        check_data_matches(model, traj, data)
        k_plot = 0 if plot_trajectory is None else plot_trajectory
        if plot is not None and not 0 <= k_plot < traj.num_trajectories:
            raise InvalidInputError(
                f"plot_trajectory {k_plot} is out of range: {data} holds "
                f"{traj.num_trajectories} trajectories (0..{traj.num_trajectories - 1})",
                param="plot_trajectory",
            )
        header = read_header(st, digest)
        subs = header["submodels"] if header["kind"] == "composite" else [digest]
        cdims = tuple(m.control_dim for m in model.subsystems) if isinstance(model, Composite) else (model.control_dim,)
        warn_idle_inputs(st, subs, driven_subsystems(traj, cdims), report)
        states, controls = as_compute_dtype(traj.states, traj.controls_or_zeros(model.control_dim), x64=wide)
        steps = traj.dt if traj.uniform else traj.step_sizes()  # each transition's own, for sampled times
        mask = traj.transition_mask() if traj.ragged else None
        metrics, predicted = evaluate(model, states, controls, steps, mesh=device_mesh(devices), mask=mask)
        predicted = np.asarray(predicted, np.float64)
    if not np.all(np.isfinite(predicted)):
        raise NumericalError("the predicted trajectories reach NaN or inf: the model is unstable on these data")
    parts = header.get("provenance", {}).get("parts")
    coordinates = [f"{p['name']}.{c}" for p in parts for c in p["coordinates"]] if parts else None
    if out is not None:
        dims = traj.meta.get("subsystem_state_dims") or [model.state_dim]
        write_trajectories(
            out,
            Trajectories(predicted, traj.controls, traj.dt, time=traj.time, lengths=traj.lengths),
            system={"kind": "phctl-model", "hash": digest},
            subsystem_state_dims=list(dims),
            coordinates=coordinates,
        )
    if plot is not None:
        from ..io.plot import plot_rollout

        groups = list(model.state_dims) if isinstance(model, Composite) else None
        length = int(traj.valid_lengths()[k_plot])  # the samples, not the padding
        plot_rollout(
            plot,
            traj.states[k_plot, :length],
            predicted[k_plot, :length],
            traj.dt if traj.uniform else traj.sample_times()[k_plot, :length],
            groups=groups,
            coordinates=coordinates,
            title=f"{header['kind']} {digest[:12]} on {Path(data).name}, trajectory {k_plot}: "
            "true (black) and predicted (dashed)",
        )
    return RolloutResult(digest, header["kind"], metrics, predicted, coordinates)

"""Roll a stored model out from each initial state under the data's controls, and score it."""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Any

import numpy as np

from .._runtime.memory import DEFAULT_MAX_MEMORY, chunk_size, format_bytes, parse_bytes
from .._runtime.parallel import device_mesh, request_devices
from .._runtime.precision import as_compute_dtype
from ..data import Trajectories, check_range
from ..ensemble import Ensemble
from ..errors import InvalidInputError, NumericalError, UsageError
from ..io.hdf5 import read_trajectories, write_trajectories
from ..io.models import ObjectHeader, load_models, object_header
from ..io.paths import refuse_overwriting_inputs
from ..io.store import StorePath, open_store
from ..metrics import evaluate, rollout_share, step_limit
from ..report import QUIET, Reporter
from ..systems import Composite
from ._naming import model_label
from .common import (
    check_data_matches,
    check_output_path,
    driven_subsystems,
    models_precision,
    refuse_mask,
    warn_idle_inputs,
)


@dataclasses.dataclass(frozen=True)
class RolloutResult:
    hash: str
    kind: str  # "phnn", "composite" or "ensemble"
    metrics: dict[str, Any]  # one_step_error, identity_one_step_error, rollout_error, mean_state_norm, ...
    predicted: np.ndarray  # [N, T+1, n], float64 (an ensemble's mean)
    coordinates: list[str] | None = None  # part.coordinate of a composite of named parts, else the data's names
    std: np.ndarray | None = None  # an ensemble's standard deviation across members, [N, T+1, n]
    band: tuple[np.ndarray, np.ndarray] | None = None  # an ensemble's 90% band (calibrated if it is)


@dataclasses.dataclass(frozen=True)
class _Prediction:
    metrics: dict[str, Any]
    predicted: np.ndarray
    extra: dict[str, np.ndarray]  # further datasets for --out
    std: np.ndarray | None = None
    band: tuple[np.ndarray, np.ndarray] | None = None


def rollout(
    ref: str,
    data: str | os.PathLike,
    *,
    out: str | os.PathLike | None = None,
    plot: str | os.PathLike | None = None,
    plot_trajectory: int | None = None,
    devices: int | str | None = None,
    against: str = "measured",
    members: bool = False,
    max_memory: int | str = DEFAULT_MAX_MEMORY,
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
        members: for an ensemble, also write every member's prediction to ``out``.
        max_memory: for an ensemble, the most its members' predictions in flight may hold, in
            bytes (or text like "2G", "512M"): the trajectories are predicted in chunks that
            fit (:func:`phctl.ensemble.rollout_bytes` each); below one trajectory's, a
            UsageError that says the least. The data and the results (the mean, the standard
            deviation and the band, and ``members``) come beside it. A single model holds one
            prediction and ignores it.

    An ensemble is predicted by all its members in one program: the metrics are the
    ensemble mean's, with each member's, the spread and the coverage of the 90% band
    (docs/ensembles.md); ``out`` holds the mean, ``states_std`` and the band.

    Returns:
        A :class:`RolloutResult`.
    """
    refuse_overwriting_inputs({"out": out, "plot": plot}, {"data": data})
    max_bytes = parse_bytes(max_memory)
    _check_request(out, plot, plot_trajectory, against)
    request_devices(devices)  # before JAX computes anything
    traj = read_trajectories(data)  # first: a bad file is refused before any model is loaded
    if against == "clean":
        try:
            traj = traj.against_clean()
        except InvalidInputError as e:
            raise InvalidInputError(f"{data}: {e}; score against the measured states") from None
    st = open_store(store)
    digest = st.resolve(ref)
    header = object_header(st, digest)
    if header.kind == "ensemble" and devices is not None:
        raise UsageError("devices shares one model's trajectories out; an ensemble runs on one", param="devices")
    if members and header.kind != "ensemble":
        raise UsageError(f"members needs an ensemble; {ref!r} is a {header.kind}", param="members")
    with models_precision(x64, st, [digest], report) as wide:
        (digest,), (model,) = load_models(st, [digest])
        hidden = getattr(model, "hidden", 0)
        k_plot = _check_against(model, traj, data, devices, wide, plot, plot_trajectory)
        first_hash = header.members[0] if header.kind == "ensemble" else digest  # an ensemble's member 0
        first = object_header(st, first_hash)
        subs = list(first.submodels) if first.kind == "composite" else [first_hash]
        structure = model.stacked if isinstance(model, Ensemble) else model
        cdims = (
            tuple(m.control_dim for m in structure.subsystems)
            if isinstance(structure, Composite)
            else (structure.control_dim,)
        )
        warn_idle_inputs(st, subs, driven_subsystems(traj, cdims), report)
        states, controls = as_compute_dtype(traj.states, traj.controls_or_zeros(model.control_dim), x64=wide)
        steps = traj.dt if traj.uniform else traj.step_sizes()  # each transition's own, for sampled times
        # The metrics count transitions that are data (not padding) with no masked sample at
        # either end; the rollout itself runs through every sample, masked or not.
        mask = traj.clean_transitions() if traj.mask is not None else traj.transition_mask() if traj.ragged else None
        if isinstance(model, Ensemble) and hidden:
            prediction = _predict_hidden_ensemble(model, header, traj, states, controls, members)
        elif isinstance(model, Ensemble):
            prediction = _predict_ensemble(model, header, states, controls, steps, mask, members, max_bytes, report)
        elif hidden:
            prediction = _predict_hidden(model, traj, states, controls)
        else:
            metrics, predicted = evaluate(model, states, controls, steps, mesh=device_mesh(devices), mask=mask)
            prediction = _Prediction(metrics, np.asarray(predicted, np.float64), {})
    predicted = prediction.predicted
    if traj.mask is not None:
        prediction = dataclasses.replace(prediction, metrics={**prediction.metrics, **masked_counts(traj)})
        _note_masked(traj, data, report)
    if not np.all(np.isfinite(predicted)):
        raise NumericalError("the predicted trajectories reach NaN or inf: the model is unstable on these data")
    coordinates = _coordinates(first, traj)
    if out is not None:
        dims = traj.meta.get("subsystem_state_dims") or [traj.state_dim]
        write_trajectories(
            out,
            Trajectories(predicted, traj.controls, traj.dt, time=traj.time, lengths=traj.lengths),
            system={"kind": "phctl-model", "hash": digest},
            subsystem_state_dims=list(dims),
            coordinates=coordinates,
            extra=prediction.extra,
        )
    if plot is not None:
        title = f"{header.kind} {model_label(st, digest, ref)} on {Path(data).name}, trajectory {k_plot}"
        _plot(plot, traj, k_plot, prediction, structure, coordinates, title)
    return RolloutResult(
        digest, str(header.kind), prediction.metrics, predicted, coordinates, prediction.std, prediction.band
    )


def masked_counts(traj: Trajectories) -> dict[str, int]:
    """How much of ``traj`` its mask leaves out of the metrics: the states with a masked coordinate
    (``masked_samples``), the masked values, and the transitions that were scored."""
    return {
        "masked_samples": int(traj.masked_states().sum()),
        "masked_values": int(traj.mask.sum()) if traj.mask is not None else 0,
        "scored_transitions": int(traj.clean_transitions().sum()),
    }


def _note_masked(traj: Trajectories, data, report: Reporter) -> None:
    """One line on what the mask left out, and a warning where a rollout starts at a masked state."""
    counts = masked_counts(traj)
    report.note(
        f"{data}: {counts['masked_samples']} masked sample(s) left out of the metrics "
        f"({counts['scored_transitions']} transitions scored)"
    )
    starts = np.flatnonzero(traj.masked_states()[:, 0])
    if starts.size:
        report.warn(
            f"{data}: trajector{'y' if starts.size == 1 else 'ies'} {', '.join(map(str, starts[:5]))}"
            f"{' ...' if starts.size > 5 else ''} start at a masked sample; their rollouts start from the clipped values"
        )


def _check_against(model, traj: Trajectories, data, devices, wide: bool, plot, plot_trajectory) -> int:
    """Refuse data the loaded ``model`` cannot be rolled out on, before anything is compiled;
    the index of the trajectory to plot."""
    check_data_matches(model, traj, data, hidden_ok=True)
    if getattr(model, "hidden", 0):
        check_hidden_data(model, traj, data, devices)
    check_range(traj, data, wide)
    k_plot = 0 if plot_trajectory is None else plot_trajectory
    if plot is not None and not 0 <= k_plot < traj.num_trajectories:
        raise UsageError(
            f"plot_trajectory {k_plot} is out of range: {data} holds "
            f"{traj.num_trajectories} trajectories (0..{traj.num_trajectories - 1})",
            param="plot_trajectory",
        )
    return k_plot


def check_hidden_data(model, traj: Trajectories, path, devices) -> None:
    """What a rollout of a model with hidden coordinates needs: one device, and of the data what
    :func:`check_hidden_records` asks."""
    if devices is not None:
        raise UsageError("a model with hidden coordinates rolls out on one device; leave out devices", param="devices")
    check_hidden_records((model.stacked if isinstance(model, Ensemble) else model).config, traj, path)


def check_hidden_records(config, traj: Trajectories, path) -> None:
    """What simulating the records ``traj`` by a model of ``config`` (with hidden coordinates)
    needs: the inputs (where the model has any), no mask, and enough samples in each trajectory
    to estimate its hidden start."""
    if config.control_dim and traj.controls is None:
        raise InvalidInputError(
            f"{path}: holds no controls, but the model takes {config.control_dim} input(s) and its hidden start is "
            "estimated from them: give the recorded inputs"
        )
    refuse_mask(traj, path, "a rollout of a model with hidden coordinates")
    samples = config.hidden_samples
    shortest = int(traj.valid_lengths().min())
    if shortest < samples + 1:
        raise InvalidInputError(
            f"{path}: a trajectory holds {shortest} sample(s), but the model estimates each trajectory's hidden start "
            f"from its first {samples} samples and predicts the rest: give trajectories of at least {samples + 1}"
        )


def hidden_metrics(model, traj: Trajectories, *, x64: bool) -> dict[str, Any]:
    """The metrics ``phctl rollout`` reports of ``model`` (with hidden coordinates) on ``traj``."""
    states, controls = as_compute_dtype(traj.states, traj.controls_or_zeros(model.control_dim), x64=x64)
    return _predict_hidden(model, traj, states, controls).metrics


def hidden_calibration_on(ensemble: Ensemble, data: Trajectories, x64: bool) -> dict:
    """The band's calibration of an ensemble with hidden coordinates on the records ``data``, each
    simulated whole by every member (:func:`phctl.ensemble.rollout_calibration`), with their hash."""
    from ..ensemble import rollout_calibration

    states, controls = as_compute_dtype(data.states, data.controls_or_zeros(ensemble.control_dim), x64=x64)
    predicted, _ = hidden_member_simulations(ensemble, data, states, controls)
    mask = _valid_samples(data)[:, 1:] if data.ragged else None
    return {**rollout_calibration(predicted, data.states, mask), "data_sha256": data.content_hash()}


def _predict_hidden(model, traj: Trajectories, states, controls) -> _Prediction:
    """A model with hidden coordinates: each trajectory's hidden start estimated from its first
    samples, then simulated whole; the metrics on the measured coordinates; the hidden ones
    predicted as ``hidden_states`` for ``out``."""
    from ..training import START_STEPS, simulate_hidden

    steps = _hidden_steps(traj, states, controls)
    full = np.asarray(
        simulate_hidden(model, states, controls, steps, max_step=step_limit(steps, states.dtype)), np.float64
    )
    n = traj.state_dim
    predicted, hidden = full[..., :n], full[..., n:]
    metrics: dict[str, Any] = {
        **_simulation_scores(predicted, traj),
        "hidden": model.hidden,
        "hidden_start_samples": model.config.hidden_samples,
        "hidden_start": f"encoder, then {START_STEPS} Gauss-Newton steps on the first samples",
    }
    return _Prediction(metrics, predicted, {"hidden_states": hidden})


def _hidden_steps(traj: Trajectories, states, controls) -> np.ndarray:
    """Each transition's time step [N, T], in the compute dtype, as simulate_hidden takes them."""
    return np.broadcast_to(np.asarray(traj.step_sizes(), states.dtype), controls.shape[:2])


def _valid_samples(traj: Trajectories) -> np.ndarray:
    """[N, T+1]: which samples are data (not padding)."""
    return np.arange(traj.states.shape[1])[None, :] < traj.valid_lengths()[:, None]


def _simulation_scores(predicted: np.ndarray, traj: Trajectories) -> dict[str, Any]:
    """The figures of whole simulations ``predicted`` [N, T+1, n] of the records ``traj``: the
    rollout error and share over the predicted samples, and the simulation error's RMS per
    measured coordinate over every sample (the benchmarks' figure)."""
    valid = _valid_samples(traj)
    truth = np.asarray(traj.states, np.float64)
    error = np.where(valid[..., None], predicted - truth, 0.0)
    later = valid[:, 1:]
    norms = np.linalg.norm(error[:, 1:], axis=-1)
    return {
        "rollout_error": float(norms[later].mean()),
        "rollout_share": float(rollout_share(predicted, truth, later)),
        "mean_state_norm": float(np.linalg.norm(truth[:, 1:], axis=-1)[later].mean()),
        "simulation_rms": [float(v) for v in np.sqrt((error**2).sum((0, 1)) / valid.sum())],
    }


def hidden_member_simulations(
    ensemble: Ensemble, traj: Trajectories, states, controls
) -> tuple[np.ndarray, np.ndarray]:
    """(the members' simulations of the records ``traj`` (``states`` and ``controls``: theirs in the
    compute dtype) in the measured coordinates [M, N, T+1, n], and in each member's own hidden
    ones [M, N, T+1, hidden]), each member from its own estimated start."""
    from ..ensemble import simulate_hidden_members

    full = simulate_hidden_members(ensemble, states, controls, _hidden_steps(traj, states, controls))
    n = traj.state_dim
    return full[..., :n], full[..., n:]


def _predict_hidden_ensemble(
    model: Ensemble, header: ObjectHeader, traj: Trajectories, states, controls, members: bool
) -> _Prediction:
    """An ensemble of models with hidden coordinates: every member simulates each record whole
    from its own estimated start; the mean's figures (:func:`_simulation_scores`), each
    member's, the spread and the 90% band (calibrated where the ensemble was) on the measured
    coordinates. Each member's hidden coordinates are written apart (``member_hidden_states``):
    they are identified only up to an affine map of their own, so they are not averaged."""
    from ..ensemble import band
    from ..training import START_STEPS

    predicted, hidden = hidden_member_simulations(model, traj, states, controls)
    mean, std = predicted.mean(0), predicted.std(0)
    later = _valid_samples(traj)[:, 1:]
    truth = np.asarray(traj.states, np.float64)
    calibration = header.calibration
    scales = None if calibration is None else np.asarray(calibration["scales"], np.float64)
    centre, half = band(predicted, scales)
    inside = (np.abs(truth - centre) <= half)[:, 1:][later]
    each = [_simulation_scores(p, traj) for p in predicted]
    metrics: dict[str, Any] = {
        **_simulation_scores(mean, traj),
        "members": [{k: m[k] for k in ("rollout_error", "simulation_rms")} for m in each],
        "median_member_rollout_error": float(np.median([m["rollout_error"] for m in each])),
        "spread": float(std[:, 1:][later].mean()),
        "coverage_90": float(inside.mean()),
        "calibrated": calibration is not None,
        "hidden": model.hidden,
        "hidden_start_samples": model.stacked.config.hidden_samples,
        "hidden_start": f"each member's encoder, then {START_STEPS} Gauss-Newton steps on the first samples",
    }
    extra = {
        "states_std": std,
        "band_lower": centre - half,
        "band_upper": centre + half,
        "member_hidden_states": hidden,
    }
    if members:
        extra["member_states"] = predicted
    return _Prediction(metrics, mean, extra, std, (centre - half, centre + half))


def _coordinates(first: ObjectHeader, traj: Trajectories) -> list[str] | None:
    """The coordinates' names: a composite's parts' (``part.coordinate``), else the data file's,
    else those the model (an ensemble's first member) was trained on; None where nothing names them."""
    provenance = first.provenance
    parts = provenance.get("parts")
    if parts:
        return [f"{p['name']}.{c}" for p in parts for c in p["coordinates"]]
    names = traj.meta.get("coordinates") or provenance.get("coordinates")
    return list(names) if names and len(names) == traj.state_dim else None


def _check_request(out, plot, plot_trajectory, against: str) -> None:
    """Refuse outputs that cannot be written and options that contradict, before any work."""
    check_output_path(out)
    if plot is None and plot_trajectory is not None:
        raise UsageError("plot_trajectory needs plot FILE", param=("plot_trajectory", "plot"))
    if plot is not None:
        from ..io.plot import PLOT_SUFFIXES, pyplot

        check_output_path(plot, PLOT_SUFFIXES)
        pyplot()  # refuse now, before any work, if matplotlib is missing
    if against not in ("measured", "clean"):
        raise UsageError(f"against must be 'measured' or 'clean', got {against!r}", param="against")


def _plot(plot, traj: Trajectories, k: int, prediction: _Prediction, structure, coordinates, title: str) -> None:
    """Trajectory ``k``: true against predicted, with an ensemble's band shaded."""
    from ..io.plot import plot_rollout

    length = int(traj.valid_lengths()[k])  # the samples, not the padding
    shown = prediction.band
    plot_rollout(
        plot,
        traj.states[k, :length],
        prediction.predicted[k, :length],
        traj.dt if traj.uniform else traj.sample_times()[k, :length],
        groups=list(structure.state_dims) if isinstance(structure, Composite) else None,
        coordinates=coordinates,
        band=None if shown is None else (shown[0][k, :length], shown[1][k, :length]),
        title=title
        + ": true (black) and predicted (dashed)"
        + ("; shaded: the members' 90% band" if shown is not None else ""),
    )


def _predict_ensemble(
    model: Ensemble,
    header: ObjectHeader,
    states,
    controls,
    steps,
    mask,
    members: bool,
    max_bytes: int,
    report: Reporter,
) -> _Prediction:
    """Every member, the trajectories in chunks under ``max_bytes``; the mean's metrics, the
    members', the spread and the band."""
    from ..ensemble import rollout_bytes, summarise_members, summary_metrics

    count, length, n = states.shape
    each = rollout_bytes(model.size, length - 1, n, states.dtype.itemsize)
    chunk = chunk_size(
        count,
        each,
        max_bytes,
        unit="trajectory",
        detail=f"{model.size} members x {length:,} states x {n:,} coordinates",
    )
    if chunk < count:
        report.note(
            f"the members predict {-(-count // chunk)} chunks of {chunk} trajectories, one after another, to hold "
            f"at most {format_bytes(max_bytes)} of predictions at once (max_memory)"
        )
    calibration = header.calibration
    scales = None if calibration is None else np.asarray(calibration["scales"], np.float64)
    summary = summarise_members(model, states, controls, steps, mask, chunk=chunk, keep_members=members)
    metrics = summary_metrics(states, summary, mask=mask, scales=scales)
    metrics["calibrated"] = calibration is not None
    half = summary.half if scales is None else summary.half * scales
    lower, upper = summary.centre - half, summary.centre + half
    extra = {"states_std": summary.std, "band_lower": lower, "band_upper": upper}
    if summary.members is not None:
        extra["member_states"] = summary.members
    return _Prediction(metrics, summary.mean, extra, summary.std, (lower, upper))

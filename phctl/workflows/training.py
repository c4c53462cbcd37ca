"""Train submodels on one part's trajectories and store them, with provenance."""

from __future__ import annotations

import dataclasses
import os
import time
from collections.abc import Callable
from typing import get_args

import numpy as np

from .._runtime.ahead import compile_ahead
from .._runtime.host import to_device
from .._runtime.parallel import (
    core_count,
    device_mesh,
    is_writer,
    request_devices,
    request_one_thread_for_small_steps,
    start_distributed,
)
from .._runtime.precision import as_compute_dtype, compute_dtype, precision
from .._runtime.stored import stored
from ..data import Trajectories, check_range, plateaus
from ..errors import InvalidInputError, UsageError
from ..io.checkpoints import checkpoint_key, load_checkpoint, remove_checkpoint, save_checkpoint
from ..io.couplings import load_matrix
from ..io.hdf5 import read_trajectories
from ..io.models import encode_ensemble, encode_phnn, put_named
from ..io.store import Store, StorePath, open_store
from ..metrics import flat_transitions, identity_one_step_error, one_step_error, one_step_figures
from ..models import (
    Identifiability,
    ModelForm,
    PHNNConfig,
    Units,
    UnitsMode,
    canonical_structure,
    check_linearisation,
    linear_samples,
    linearisation_points,
    mean_linearisation,
    whole_number,
)
from ..report import QUIET, Reporter
from ..systems import AbstractPart, parse_subsystem
from ..training import (
    LINEAR_HORIZON,
    LINEAR_RESIDUALS,
    Checkpoints,
    Curriculum,
    Masked,
    Monitor,
    TrainOptions,
    Windows,
    difference_velocities,
    fit,
    fit_ensemble,
    horizon_stages,
    init_model,
    initial_ensemble_state,
    initial_state,
    make_windows,
    refine,
    window_error,
)
from ._execution import Execution
from ._naming import name_coordinates
from .common import check_data_matches, check_new_name, outside_order_one, refuse_mask
from .ensembles import calibration_line, calibration_on, object_hash, state_statistics
from .rollouts import check_hidden_records, hidden_calibration_on, hidden_metrics
from .store import note_moves

# What ``structure_of`` sets itself, and so refuses to be given too (its form also sets
# ``dissipation`` for a lossless kind, which it overrides).
STRUCTURE_OF_SETS = (
    "structure_file",
    "structure",
    "dissipation_on",
    "dissipation_diagonal",
    "hamiltonian",
    "input_on",
    "periodic",
    "velocities",
    "mass",
    "input_map",
)


def phnn_config(form: ModelForm, state_dim: int, control_dim: int, *, custom: bool) -> PHNNConfig:
    """The PHNNConfig of ``form`` for data of these dimensions; a J from a file makes the structure custom."""
    return (dataclasses.replace(form, structure="custom") if custom else form).config(state_dim, control_dim)


@dataclasses.dataclass(frozen=True)
class TrainedModel:
    """One stored submodel: its hash, name, provenance and the energy check's verdict."""

    hash: str
    name: str | None
    seed: int
    provenance: dict
    identifiability: Identifiability
    suggested_fix: dict | None


@dataclasses.dataclass(frozen=True)
class TrainResult:
    """What :func:`train` stored (empty on the processes of a multi-host run other than process 0)."""

    models: list[TrainedModel]
    steps: int
    seconds: float
    devices: int  # the mesh size (1: one device)
    ensemble: bool
    ensemble_hash: str | None = None  # with seeds: the ensemble object listing the members
    calibration: dict | None = None  # with seeds and held-out data: the band's calibration
    calibrated_on: str | None = None  # what it was calibrated on (a path, or the validation share)


def train(
    data: str | os.PathLike,
    *,
    test: str | os.PathLike | None = None,
    form: ModelForm = ModelForm(),
    options: TrainOptions = TrainOptions(),
    execution: Execution = Execution(),
    structure_file: str | os.PathLike | None = None,
    structure_of: str | None = None,
    name: str | None = None,
    store: StorePath = None,
    x64: bool = False,
    val_fraction: float = 0.0,
    units: UnitsMode = "auto",
    report: Reporter = QUIET,
) -> TrainResult:
    """Train one model per seed on ``data``, store and name them.

    Arguments:
        data: training trajectories (HDF5).
        test: held-out trajectories, evaluated at the end (and every ``eval_every`` steps).
        form: the PHNN's form (:class:`ModelForm`: what it leaves out takes PHNNConfig's
            defaults); ``structure_file`` (a .npy J) replaces its structure.
        structure_of: a kind of part (``dc-motor:K=0.8``): train with the J it declares and
            the R and H forms that make its energy identifiable (``AbstractPart.training_form``);
            the data must be that kind's (its dimensions), and the part is recorded.
        options: steps, batch size, learning rate, schedule, horizon (windows of K steps, or a
            curriculum growing K), keep and patience; its seed is replaced by each seed.
        execution: seeds, devices, checkpoints (see :class:`Execution`).
        name: name the model; with seeds, the ensemble object (which lists the members) is
            NAME and its members NAME-SEED. With seeds and held-out data (``test``, else the
            ``val_fraction`` held out) the ensemble's 90% band is calibrated on them.
        store: the store (path or Store; None: the default one).
        x64: compute and store in float64.
        units: "standardise": the networks see the data standardised by the training data's
            units (a scale per coordinate, a time scale and an input scale, stored in the
            model's config), and the model stays port-Hamiltonian in the data's units
            (docs/units.md); "raw": they see the raw values, as models of before; "auto":
            standardise where the raw values are far from order one (``needs_units``).
        val_fraction: hold out this share of the trajectories (whole ones, at least one; with
            too few trajectories, the last share of each one's transitions) and evaluate them
            between blocks (every ``eval_every`` steps, else every 1,000); with
            ``options.keep == "best"`` the model of the lowest validation error is stored,
            and ``options.patience`` stops early. The model records which it is.
        report: where notes, warnings and progress go.

    Returns:
        A :class:`TrainResult`.
    """
    check_train_request(options, execution, val_fraction)
    check_hidden_request(form, options)
    seeds, run = _members(execution, options)
    kept = len(seeds) if execution.ensemble else 1  # with restarts: one of the seeds
    names = [f"{name}-{s}" for s in seeds] if name is not None and execution.ensemble else [name] * kept
    for n in {*names, name}:
        check_new_name(n)
    part = None if structure_of is None else parse_subsystem(structure_of)
    given = form
    form = form_of_part(form, part, structure_file)
    check_structure_file(form, structure_file is not None)
    devices = _request_hardware(run, options, len(seeds))
    with precision(x64) as wide:
        source = read_trajectories(data)
        check_range(source, data, wide)  # at load: before any program is compiled
        named = source.meta.get("coordinates")  # the coordinates' names, if the file records them
        warn_plateaus(source, data, named, report)
        # A linkage's form in velocities: measured, or hidden (the data hold its positions alone).
        positions_alone = bool(given.hidden) and part is not None and part.state_dim == 2 * source.state_dim
        if part is not None and (source.meta.get("velocities") is not None or positions_alone):
            trained = part.training_form(velocities=True)
            if given.friction is not None:  # the user's choice over the kind's
                trained.pop("friction", None)
            form = dataclasses.replace(given, **trained)
        form = name_coordinates(form, named, data)
        train_data, val_data, held_out = split_validation(source, val_fraction, data)
        test_data = read_trajectories(test) if test is not None else None
        if test is not None and test_data is not None:
            check_range(test_data, test, wide)
        J = load_matrix(structure_file, "structure") if structure_file is not None else None
        if part is not None:
            check_part_fits(part, train_data, data, hidden=form.hidden or 0)
            # In measured velocities a linkage's (q, p) J is the canonical one its mass carries over.
            J = None if form.velocities else part.structure_matrix()
        job = _Job(
            train_data=train_data,
            test_data=test_data,
            config=with_units(
                phnn_config(form, train_data.state_dim, train_data.control_dim, custom=J is not None),
                train_data,
                J,
                units,
                data,
                report,
            ),
            J=J,
            options=dataclasses.replace(options, seed=seeds[0]),
            execution=run,
            seeds=seeds,
            x64=wide,
            val_data=val_data,
            held_out=held_out,
            source_hash=source.content_hash(),
            source_shape=list(source.states.shape),
            part=None
            if part is None
            else {**part.describe(), "coordinates": list(part.coordinates), "inputs": list(part.inputs)},
            coordinates=None if named is None else list(named),
        )
        if job.config.hidden:  # the hidden start's encoder reads every sample of a window's first ones
            refuse_mask(job.train_data, data, "train --hidden")
        st = open_store(store)
        mesh = _mesh(job, devices, report)
        if test_data is not None:
            _check_test_data(job.config, test_data, test)
        trained = _fit(job, st, mesh, report)
        trained, job = _best_restart(trained, job, execution)
        key, elapsed = trained.key, trained.seconds
        results, figures = _figures(job, trained.results, trained.starts, trained.inputs)
        blobs, made = _encode(job, results, figures, mesh)
        calibrated = _calibration(job, [r.model for r in results], test) if job.ensemble else None
        calibration = None if calibrated is None else calibrated[0]
    size = 1 if mesh is None else mesh.size
    if not is_writer():
        return TrainResult([], options.steps, elapsed, size, job.ensemble)
    if job.ensemble:  # the ensemble object, written with its members under one lock
        provenance = {"seeds": seeds, "data_sha256": job.source_hash, **state_statistics(job.train_data)}
        blobs = [*blobs, encode_ensemble([object_hash(b) for b in blobs], provenance, calibration)]
        names = [*names, name]
    digests = put_named(st, blobs, names)
    note_moves(st, report)
    remove_checkpoint(st, key)
    stored = [TrainedModel(d, n, s, p, i, f) for d, n, (s, p, i, f) in zip(digests, names, made)]
    result = TrainResult(
        stored,
        options.steps,
        elapsed,
        size,
        job.ensemble,
        digests[-1] if job.ensemble else None,
        calibration,
        None if calibrated is None else calibrated[1],
    )
    _summarise(result, test_data is not None, name, report, general=job.config.structure == "general")
    if job.config.velocities and job.config.input_map:
        report.note(
            "velocities with a known input map: the inputs' unit fixes the scale of H, the mass M and R "
            "(forces on the momenta p = M v)"
        )
    elif job.config.velocities:
        report.note(
            "velocities: H, the masses M and R are determined up to one common scale c (c H, c M and R / c "
            "give the same motion); compare masses by their ratios"
        )
    return result


def warn_plateaus(data: Trajectories, path, named, report: Reporter) -> None:
    """One warning per coordinate of a file without a mask that sits at exactly its maximum or
    minimum for a run of samples (``phctl.data.plateaus``): what a sensor that clips records.
    A warning, not a refusal: a plant can rest at an extreme (an empty tank, a pendulum at its
    stop), and nothing in the samples tells the two apart; the user who knows marks them."""
    if data.mask is not None:
        return  # the file says which samples are clipped
    for p in plateaus(data):
        label = named[p.coordinate] if named else str(p.coordinate)
        extreme = "maximum" if p.side == "above" else "minimum"
        report.warn(
            f"{path}: coordinate {label} sits at its {extreme} {p.value:g} for {p.samples} samples in a row "
            f"(trajectory {p.trajectory}): if its sensor clipped there, mark it (phctl import-csv "
            f"--clip-{p.side} {label}={p.value:g}, or a 'mask' dataset: docs/FORMATS.md), or the loss fits the "
            "clipped values"
        )


def check_train_request(options: TrainOptions, execution: Execution, val_fraction: float) -> None:
    """Refuse a combination of options that cannot train, before anything is read."""
    if not 0 <= val_fraction < 1:
        raise UsageError(f"val_fraction must be in [0, 1), got {val_fraction}", param="val_fraction")
    options.check_validation(bool(val_fraction))
    if options.refine and execution.ensemble:
        raise UsageError("refine trains one model at a time; leave out seeds", param=("refine", "seeds"))
    if execution.restarts > 1 and not val_fraction:
        raise UsageError(
            "restarts keep the seed of the lowest validation error; give val_fraction (e.g. 0.2)",
            param=("restarts", "val_fraction"),
        )
    if execution.restarts > 1 and options.refine:
        raise UsageError("refine trains one model at a time; leave out restarts", param=("refine", "restarts"))


def _members(execution: Execution, options: TrainOptions) -> tuple[list[int], Execution]:
    """The seeds to train, and how: with restarts, each as an ensemble's member (one is stored)."""
    if execution.restarts > 1:
        seeds = [options.seed + i for i in range(execution.restarts)]
        return seeds, dataclasses.replace(execution, seeds=tuple(seeds), restarts=1)
    return list(execution.seeds) if execution.seeds is not None else [options.seed], execution


def _best_restart(trained: _Trained, job: _Job, execution: Execution) -> tuple[_Trained, _Job]:
    """Of the restarts' trained members, the one whose stored model (by ``keep``: the best by
    validation, or the last) has the lowest validation error, ties to the first seed: the
    training and the job of that seed's single-model run, with what the restarts were
    recorded (:func:`_encode`). Each member equals its seed's own run bit for bit. Without
    restarts, ``trained`` and ``job`` as they are."""
    if execution.restarts == 1:
        return trained, job
    errors = [_kept_validation_error(r.selection) for r in trained.results]
    i = int(np.argmin(errors))
    starts = None if trained.starts is None else ([trained.starts[0][i]], trained.starts[1])
    finite = [e if np.isfinite(e) else None for e in errors]  # JSON has no infinity: a diverged member's is null
    record = {"seeds": list(job.seeds), "validation_errors": finite, "chosen": job.seeds[i]}
    chosen = dataclasses.replace(trained, results=[trained.results[i]], starts=starts)
    return chosen, dataclasses.replace(job, seeds=[job.seeds[i]], execution=execution, restarts=record)


def _kept_validation_error(selection: dict | None) -> float:
    """The validation error of the model a training stored (its selection record's)."""
    if selection is None:  # not reached: restarts need validation data
        return float("inf")
    error = selection["best_error"] if selection["keep"] == "best" else selection["final_error"]
    return float(error) if np.isfinite(error) else float("inf")


def _check_test_data(config: PHNNConfig, test_data: Trajectories, test) -> None:
    """Held-out data a model of ``config`` can be scored on; with hidden coordinates, as phctl
    rollout scores it (each record simulated whole from its estimated start)."""
    check_data_matches(config, test_data, test, hidden_ok=True)
    if config.hidden:
        check_hidden_records(config, test_data, test)


def check_hidden_request(form: ModelForm, options: TrainOptions) -> None:
    """A whole number of hidden coordinates and, with some, windows long enough to hold the
    samples the start is estimated from (refused before anything is read)."""
    if form.hidden is None or not whole_number("hidden", form.hidden, 0):
        return
    samples = form.hidden_samples if form.hidden_samples is not None else PHNNConfig.hidden_samples
    if isinstance(samples, int) and options.horizon[0] < max(2, samples):
        raise UsageError(
            f"hidden coordinates train on simulation windows that hold the {samples} samples their start is "
            f"estimated from (one-step prediction of a hidden state is undefined): give horizon K >= "
            f"{max(2, samples)}, e.g. --horizon {max(64, 2 * samples)}",
            param=("horizon", "hidden"),
        )


def check_structure_file(form: ModelForm, given: bool) -> None:
    """A general structure learns J: a J from a file (or a kind's) contradicts it."""
    if given and form.structure == "general":
        raise UsageError(
            "structure 'general' learns J(x), which structure_file would give; give one or the other",
            param=("structure", "structure_file"),
        )


def form_of_part(form: ModelForm, part: AbstractPart | None, structure_file) -> ModelForm:
    """``form`` with a part's training form (``structure_of``), which it must not contradict."""
    if part is None:
        return form
    chosen = form.chosen()
    for field in STRUCTURE_OF_SETS:
        if structure_file is not None if field == "structure_file" else field in chosen:
            raise UsageError(
                f"structure_of sets what {field} would; give one or the other", param=("structure_of", field)
            )
    return dataclasses.replace(form, **part.training_form())


@dataclasses.dataclass(frozen=True)
class _Job:
    """What one training computes: the data, the model's config, the options and the seeds."""

    train_data: Trajectories
    test_data: Trajectories | None
    config: PHNNConfig
    J: np.ndarray | None
    options: TrainOptions
    execution: Execution
    seeds: list[int]
    x64: bool
    part: dict | None = None  # the kind of part the model was trained as (structure_of)
    val_data: Trajectories | None = None  # the held-out validation trajectories
    held_out: tuple = ()  # their indices in the data file, or ("after_state", k) held out by time
    source_hash: str = ""  # the data file's content hash (before holding out)
    source_shape: list | None = None
    coordinates: list[str] | None = None  # the data file's names of the coordinates, if it records them
    restarts: dict | None = None  # with restarts: the seeds trained, their validation errors, the one kept

    @property
    def ensemble(self) -> bool:
        return self.execution.ensemble

    def checkpoint_key(self, mesh) -> str:
        """The key of this run's checkpoint: everything that determines the models."""
        determinants: dict = {"dtype": "float64"} if self.x64 else {}
        if self.ensemble:  # exact members do not depend on the devices; vmapped ones depend on their company
            determinants["seeds"] = list(self.seeds)
            if self.execution.vectorize:
                determinants["vectorized_on_devices"] = 1 if mesh is None else mesh.size
        return checkpoint_key(
            data=self.train_data.content_hash(),
            config=self.config.to_json(),
            options=self.options.to_json(),
            structure=None if self.J is None else self.J.tolist(),
            test=None if self.test_data is None else self.test_data.content_hash(),
            eval_every=self.execution.eval_every,
            **determinants,
            **({"validation": list(self.held_out)} if self.held_out else {}),
        )


def needs_units(states: np.ndarray, units: Units, angles: tuple[int, ...] = ()) -> bool:
    """Whether "auto" standardises: a coordinate's RMS (offset included; angles, which the
    networks see as cos and sin, left out) or the time scale outside ORDER_ONE, where tanh
    networks of the raw values saturate or see nothing. On data of
    order one, such as the paper's, the raw values train composites as well or better
    (benchmarks/README.md, "Units on data of order one"), and the models stay as they were."""
    rms = np.delete(np.sqrt(np.mean(np.square(states), axis=0)), list(angles))
    return outside_order_one(rms) or outside_order_one(units.time_scale)


def with_units(config: PHNNConfig, data: Trajectories, J, mode: str, path, report: Reporter) -> PHNNConfig:
    """``config`` with the training data's units (see :class:`phctl.models.Units`), as ``mode`` says."""
    if mode not in get_args(UnitsMode):
        raise UsageError(f"units must be one of {', '.join(get_args(UnitsMode))}, got {mode!r}", param="units")
    if mode == "raw":
        return config
    if J is None and config.structure == "general":  # J is learned: the time scale alone sets the energy's
        J = np.zeros((config.state_dim, config.state_dim))
    elif J is None:
        J = canonical_structure(config.state_dim, interleaved=config.structure == "interleaved")
    if config.hidden and config.velocities:  # the hidden velocities' units: those of the positions' differences
        data = with_difference_velocities(data, config.angles)
    valid = np.arange(data.states.shape[1])[None, :] < data.valid_lengths()[:, None]
    x, u, xn = data.transitions(config.control_dim)
    rates = (xn - x) / data.transition_steps()[:, None]
    controls = u if data.controls is not None and config.control_dim else None
    states = data.states[valid]
    if config.hidden and not config.velocities:  # hidden coordinates keep center 0 and scale 1: the encoder's own units
        states, rates = (np.pad(a, ((0, 0), (0, config.hidden))) for a in (states, rates))
    units, constant = Units.of_data(states, rates, controls, np.asarray(J, float), config.angles)
    constant = tuple(i for i in constant if i < config.measured_dim)
    if mode == "auto" and not needs_units(data.states[valid], units, config.angles):
        return config
    if mode == "auto":
        report.note(f"{path}: values far from order one; the networks see them standardised (--units raw: as they are)")
    if constant:
        report.note(
            f"{path}: state coordinate(s) {', '.join(map(str, constant))} do not vary in the training data; "
            "they keep scale 1"
        )
    return dataclasses.replace(config, units=units)


def with_difference_velocities(data: Trajectories, angles) -> Trajectories:
    """``data`` of positions alone with their velocities appended, from central differences
    over each trajectory's own samples (:func:`phctl.training.difference_velocities`); the
    padding's stay zero."""
    wrapped = np.asarray([i in angles for i in range(data.state_dim)])
    v = difference_velocities(data.states, data.step_sizes(), wrapped)
    mask = None if data.mask is None else np.concatenate([data.mask, data.mask], -1)
    return dataclasses.replace(data, states=np.concatenate([data.states, v], -1), mask=mask)


def _request_hardware(execution: Execution, options: TrainOptions, members: int) -> int | str | None:
    """Devices and CPU threads, asked for before JAX computes anything; returns the device count."""
    devices = execution.devices
    if execution.distributed:
        start_distributed()
        devices = devices or "all"
    if devices is None and execution.ensemble and not execution.vectorize:
        # Members are bit-identical however they are shared out, so an ensemble uses the
        # hardware there is: one device per member up to the device (on a CPU: core) count.
        count = min(core_count(), members)
        request_devices(count)
        devices, one_device = "auto", count == 1
    else:
        request_devices(devices)
        one_device = devices in (None, 1, "1") or (devices == "all" and core_count() == 1)
    if one_device:
        request_one_thread_for_small_steps(options.batch_size * (members if execution.vectorize else 1))
    return devices


def _mesh(job: _Job, devices, report: Reporter):
    import jax

    if devices == "auto":
        devices = min(len(jax.devices()), len(job.seeds))
    mesh = device_mesh(devices)
    if mesh is not None and not job.ensemble and mesh.devices.flat[0].platform == "cpu":
        report.warn(
            "on a CPU, one model's minibatches split over devices train slower than on one device (every "
            "step waits for a cross-device sum); there --devices pays off for --seeds ensembles"
        )
    return mesh


def _test_error(test: Trajectories, m: int, x64: bool) -> Callable:
    """model -> its one-step error on ``test`` (each transition over its own step, padding left out)."""
    if test.uniform and not test.ragged and test.mask is None:
        ts, tu = to_device(as_compute_dtype(test.states, test.controls_or_zeros(m), x64=x64))
        tdt = np.asarray(test.dt, ts.dtype)
        return lambda model: one_step_error(model, ts, tu, tdt)
    windows = compute_windows(test, m, x64, 1)
    return lambda model: window_error(model, windows)


def _hidden_test_error(test: Trajectories, x64: bool) -> Callable:
    """model (with hidden coordinates) -> the rollout error of the records ``test``, each simulated
    whole from its estimated start: the ``rollout_error`` phctl rollout prints of them."""
    return lambda model: hidden_metrics(model, test, x64=x64)["rollout_error"]


@dataclasses.dataclass(frozen=True)
class _Trained:
    """What :func:`_fit` returns."""

    results: list  # a FitResult per member
    key: str  # the run's checkpoint key
    seconds: float
    starts: tuple | None  # for a quadratic model: (the linear starts, the windows they were fitted on)
    inputs: tuple  # :func:`trained_report`'s, which that program was compiled for while the models trained


def _fit(job: _Job, st: Store, mesh, report: Reporter) -> _Trained:
    """Train every member (resuming from a checkpoint if asked)."""

    config, options, execution, seeds = job.config, job.options, job.execution, job.seeds
    m = config.control_dim
    training_data = fit_inputs(job.train_data, options, m, job.x64)
    if options.multi_step and job.val_data is None:
        # benchmarks/README.md, "Multi-step training and validation": 1.46 px without, 0.76 with
        report.note(
            "--horizon without --val-fraction stores the last model, which can roll out worse than the "
            "one-step fit on a noisy recording; --val-fraction 0.2 --keep best keeps the best by validation "
            "(the start included)"
        )
    # With hidden coordinates there is no one-step error: the test records are simulated whole,
    # after training (:func:`_encode`) and, given eval_every, every eval_every steps.
    evaluate = None
    if job.test_data is not None and not config.hidden:
        evaluate = _test_error(job.test_data, m, job.x64)
    elif job.test_data is not None and execution.eval_every > 0:
        evaluate = _hidden_test_error(job.test_data, job.x64)
    validate: Callable | None = None
    if job.val_data is not None:  # K-step windows at the last horizon, one after another
        horizon = validation_horizon(job)
        val_windows = compute_windows(job.val_data, m, job.x64, horizon, stride=horizon)
        check_windows(val_windows, "the validation share")

        def val_error(model):
            return window_error(model, val_windows)

        validate = val_error

    key = job.checkpoint_key(mesh)
    longest = options.horizon[1] if config.hidden else LINEAR_HORIZON
    start = linear_start_windows(job.train_data, m, job.x64, longest) if config.quadratic else None
    models = [init_model(config, s, J=job.J, data=start) for s in seeds]
    inputs = _report_inputs(job, start) if not config.hidden else _hidden_report_inputs(job, start)
    state = None
    if execution.resume:
        like = initial_ensemble_state(models, options) if job.ensemble else initial_state(models[0], options)
        state = load_checkpoint(st, key, like)
        report.note(
            f"resuming from step {state.step}" if state else "no checkpoint of this run found: starting at step 0"
        )

    def save(state):  # every process takes part in gathering the state; process 0 writes it
        if is_writer():
            save_checkpoint(st, key, state)

    progress = report.progress if is_writer() else QUIET.progress
    begun = time.perf_counter()
    with progress("training", options.steps, 0 if state is None else state.step) as on_block:
        ahead = _ReportAhead(on_block, (models[0], *inputs) if mesh is None and not config.hidden else None)
        monitor = Monitor(evaluate=evaluate, eval_every=execution.eval_every, validate=validate, on_block=ahead)
        checkpoints = Checkpoints(every=execution.checkpoint_every, save=save, resume=state)
        dt = job.train_data.dt
        if job.ensemble:
            results = fit_ensemble(
                models,
                training_data,
                dt,
                options,
                seeds,
                monitor=monitor,
                checkpoints=checkpoints,
                mesh=mesh,
                vectorize=execution.vectorize,
            )
        else:
            results = [fit(models[0], training_data, dt, options, monitor=monitor, checkpoints=checkpoints, mesh=mesh)]
    if options.refine and job.val_data is not None:
        # Validated on windows of up to REFINE_HORIZON steps: on noisy recordings the one-step
        # error is mostly the noise, and a model that drifts shows only over many steps.
        horizon = min(REFINE_HORIZON, int(job.val_data.valid_lengths().min()) - 1)
        refine_windows = compute_windows(job.val_data, m, job.x64, horizon, stride=horizon)
        check_windows(refine_windows, "the validation share")

        def refine_error(model):
            return window_error(model, refine_windows)

        with progress("refining (L-BFGS)", options.refine, 0) as on_block:
            model, record = refine(results[0].model, training_data, dt, options.refine, refine_error, on_block=on_block)
        results = [dataclasses.replace(results[0], model=model, refinement={**record, "val_horizon": horizon})]
    elapsed = time.perf_counter() - begun
    ahead.wait()
    return _Trained(results, key, elapsed, None if start is None else (models, start), inputs)


REFINE_HORIZON = 64  # the longest validation windows of refine


def validation_horizon(job: _Job) -> int:
    """The validation windows' length: the last training horizon; with hidden coordinates, the
    shortest validation trajectory whole (one window each, from its encoded hidden start), as
    ``phctl rollout`` judges a record: on the cascaded tanks it kept a model of 0.073 V where
    windows of the horizon kept one of 0.087 V (benchmarks/README.md, "Closing the tanks' gap")."""
    if job.config.hidden and job.val_data is not None:
        return max(job.options.horizon[1], int(job.val_data.valid_lengths().min()) - 1)
    return job.options.horizon[1]


def check_windows(windows: Windows, what: str) -> None:
    """Refuse windows that are all gone: with a mask, no window may start at a masked state."""
    if windows.count == 0:
        raise InvalidInputError(
            f"{what} holds no window that starts at a state without masked samples; mask fewer samples, or "
            "validate on more data (--val-fraction)"
        )


class _ReportAhead:
    """The training loop's ``on_block``: passes each block's progress on, and after the first
    block starts compiling :func:`trained_report` for ``args`` (the first model and the
    report's inputs; None: not at all) on a worker thread, beside the blocks that follow.
    The training program is compiled by then, so the two compilations do not contend for the
    two cores, and the loop leaves one of them mostly idle (benchmarks/README.md, "The stored
    figures compiled beside the training loop")."""

    def __init__(self, on_block: Callable[[dict], None], args: tuple | None) -> None:
        self._on_block, self._args, self._ahead = on_block, args, None

    def __call__(self, progress: dict) -> None:
        if self._ahead is None and self._args is not None:
            self._ahead = compile_ahead(trained_report, *self._args)
        self._on_block(progress)

    def wait(self) -> None:
        """Until that compilation ends (before the program's first call)."""
        if self._ahead is not None:
            self._ahead.wait()


def _calibration(job: _Job, models: list, test) -> tuple[dict, str] | None:
    """The ensemble's band calibrated on the part's held-out data: the test data, else the validation share."""
    from ..ensemble import stack_members

    if job.test_data is not None:
        held, source = job.test_data, str(test)
    elif job.val_data is not None:
        held, source = job.val_data, "the validation share"
    else:
        return None
    stacked = stack_members(models)
    if job.config.hidden:  # each held-out record simulated whole, as rollout does (checked before training)
        return hidden_calibration_on(stacked, held, job.x64), source
    return calibration_on(stacked, held, job.x64), source


def compute_windows(  # noqa: PLR0913 - the data, then how its windows are cut
    data: Trajectories, m: int, x64: bool, horizon: int, stride: int = 1, masked: Masked = "weigh"
) -> Windows:
    """The data's windows of ``horizon`` transitions, in the compute dtype; with a mask, as
    ``masked`` says (:func:`phctl.training.make_windows`: "weigh" masked coordinates 0, or
    "drop" every window holding one)."""
    states, controls = as_compute_dtype(data.states, data.controls_or_zeros(m), x64=x64)
    return make_windows(
        states, controls, data.step_sizes(), data.lengths, horizon, stride=stride, mask=data.mask, masked=masked
    )


def linear_start_windows(data: Trajectories, m: int, x64: bool, longest: int = LINEAR_HORIZON) -> Windows:
    """The windows a quadratic H's linear start is fitted on: LINEAR_HORIZON transitions long
    (``longest`` instead: a model with hidden coordinates fits its start on windows of the
    training horizon, which hold the samples the hidden start is estimated from), or the
    shortest trajectory's length, evenly spaced so that there are at most LINEAR_RESIDUALS
    predicted states in all."""
    lengths = data.valid_lengths()
    horizon = int(min(longest, lengths.min() - 1))
    count = int(np.sum(lengths - horizon))
    stride = max(1, -(-count * horizon // LINEAR_RESIDUALS))
    return compute_windows(data, m, x64, horizon, stride=stride)


def fit_inputs(data: Trajectories, options: TrainOptions, m: int, x64: bool):
    """What :func:`phctl.training.fit` trains on: today's transitions for the one-step
    loss on uniformly sampled data (so that a model is what it always was), else windows
    with each transition's own step, in curriculum stages when the horizon grows."""
    if not options.multi_step and data.uniform and data.mask is None:
        return as_compute_dtype(*data.transitions(m), x64=x64)
    first, last = options.horizon
    stages = horizon_stages(first, last, options.steps)
    if len(stages) == 1:
        return compute_windows(data, m, x64, first)
    return Curriculum(tuple((start, compute_windows(data, m, x64, k)) for start, k in stages))


def split_validation(data: Trajectories, fraction: float, path) -> tuple[Trajectories, Trajectories | None, tuple]:
    """(training, validation, what was held out): ``fraction`` of the trajectories, at least one,
    drawn by a fixed permutation (the same for every seed, so an ensemble shares it); with too
    few trajectories for that (one long recording), the last ``fraction`` of every trajectory's
    transitions instead, held out as ("after_state", k): states k onwards."""
    if fraction == 0:
        return data, None, ()
    N = data.num_trajectories
    count = max(1, round(fraction * N))
    if count < N:
        held = np.sort(np.random.default_rng(np.random.SeedSequence([N, 0x76616C])).permutation(N)[:count])
        keep = np.setdiff1d(np.arange(N), held)
        return data.subset(keep), data.subset(held), tuple(int(i) for i in held)
    T = data.num_steps
    held_steps = round(fraction * T)
    if data.ragged or held_steps < 1 or held_steps > T // 2:
        raise UsageError(
            f"{path}: holds {N} trajector{'y' if N == 1 else 'ies'} of {T} transitions; val_fraction {fraction} "
            "would leave none to train on, or hold out more than half of each by time, or none to validate on"
            + (" (holding out by time needs trajectories of one length)" if data.ragged else ""),
            param="val_fraction",
        )
    cut = T - held_steps  # the first validation state: the last transition trained on ends there
    return data.between(0, cut), data.between(cut, T), ("after_state", cut)


def _hidden_report_inputs(job: _Job, start: Windows | None) -> tuple:
    """What a model with hidden coordinates is scored on when stored (one-step errors need the
    hidden state): the linear start's windows of the training data (``start``, at the last
    horizon, evenly spaced, at most LINEAR_RESIDUALS predicted states), the same windows as the
    check against that start, so that one program scores both; without a start, windows cut
    the same way."""
    if start is not None:
        return (start,)
    return (linear_start_windows(job.train_data, job.config.control_dim, job.x64, job.options.horizon[1]),)


def _report_inputs(job: _Job, start: Windows | None) -> tuple:
    """What :func:`trained_report` takes besides the model: (the training data's transitions
    or windows of one, the identity predictor's states or None, the linearisation points,
    the linear start's windows or None)."""
    data = job.train_data
    if data.uniform and not data.ragged and data.mask is None:
        states_c, controls_c = as_compute_dtype(
            data.states, data.controls_or_zeros(job.config.control_dim), x64=job.x64
        )
        error_data = (states_c, controls_c, np.asarray(data.dt, states_c.dtype))
    else:  # every transition once; with a mask, those with no masked sample
        error_data = compute_windows(data, job.config.control_dim, job.x64, 1, masked="drop")
    points = linearisation_points(data.states, job.config.state_dim).astype(compute_dtype(job.x64))
    identity_states = None if data.ragged or data.mask is not None else data.states
    return error_data, identity_states, points, start


def _figures(job: _Job, results: list, starts: tuple | None, inputs: tuple) -> tuple[list, list]:
    """Each result's figures from one compiled program (:func:`trained_report`, on
    ``inputs`` from :func:`_report_inputs`): its one-step error, the identity predictor's and
    the identifiability samples. A quadratic model is replaced by its linear start where
    training made the error over the start's windows of the training data worse (Adam on the
    one-step loss of a short noisy recording can fit its noise, which a rollout of 16 steps
    shows), and that check is recorded either way. The start's figures come from the same
    program, compiled once."""
    if job.config.hidden:
        return _hidden_figures(results, starts, inputs[0])
    chosen, figures = [], []
    for i, result in enumerate(results):
        trained = trained_report(result.model, *inputs)
        if starts is not None:
            started = starts[0][i]
            start = trained_report(started, *inputs)
            before, after = float(np.asarray(start[3])), float(np.asarray(trained[3]))
            kept = "trained" if after <= before else "start"
            record = _start_record(started, starts[1], before, after)
            model = result.model if kept == "trained" else started
            result = dataclasses.replace(result, model=model, start={**record, "kept": kept})
            trained = trained if kept == "trained" else start
        chosen.append(result)
        figures.append(trained[:3])
    return chosen, figures


def _start_record(started, windows: Windows, before: float, after: float) -> dict:
    """The check of a trained model against its linear start ``started`` over ``windows`` (the
    start's overflow gate too, where it has one: other models' records are as before)."""
    record = {"horizon": windows.horizon, "window_error_start": before, "window_error_trained": after}
    overflow = started.overflow_values()
    return record if overflow is None else {**record, "overflow": overflow}


def _data_provenance(job: _Job) -> dict:
    """What a trained model records of its data: hash, shape, step, inputs, names, masked samples."""
    data = job.train_data
    base = {
        "data_sha256": data.content_hash(),
        "data_shape": list(data.states.shape),
        "dt": data.dt,
        "saw_input": bool(np.any(data.driven_inputs())),
    }
    if not data.uniform:
        base["sampling"] = "recorded times"
    if job.coordinates is not None:  # recorded only where the data name them: other models hash as before
        base["coordinates"] = job.coordinates
    if data.mask is not None:  # recorded only for masked data: other models hash as before
        base["masked_samples"] = int(data.mask.sum())
    if job.held_out:
        base["data_sha256"] = job.source_hash
        base["data_shape"] = job.source_shape
    return base


def _hidden_figures(results: list, starts: tuple | None, windows: Windows) -> tuple[list, list]:
    """:func:`_figures` for models with hidden coordinates: each one's error over ``windows``
    (:func:`_hidden_report_inputs`': the linear start's windows where it has one, each from its
    encoded hidden start), and the check against that start on the same windows."""
    chosen, figures = [], []
    for i, result in enumerate(results):
        error = float(window_error(result.model, windows))
        if starts is not None:
            started = starts[0][i]
            before = float(window_error(started, starts[1]))
            kept = "trained" if error <= before else "start"
            record = _start_record(started, starts[1], before, error)
            result = dataclasses.replace(
                result, model=result.model if kept == "trained" else started, start={**record, "kept": kept}
            )
            error = error if kept == "trained" else before
        chosen.append(result)
        figures.append((error, windows.horizon))
    return chosen, figures


def _hidden_losses(figure: tuple) -> tuple[dict, dict, Identifiability]:
    """The stored losses, the identifiability record and its verdict of a model with hidden
    coordinates: its error over the training windows; the first-order check, which assumes
    every coordinate measured, is not made (docs/hidden.md: the hidden ones are identified up
    to a change of coordinates)."""
    error, horizon = figure
    record = {"first_order": False, "checked": False, "reason": "hidden coordinates"}
    return {"train_window_error": error, "train_window_horizon": horizon}, record, Identifiability(0, 0, None)


def _stored_losses(job: _Job, figure: tuple) -> tuple[dict, dict, Identifiability, dict | None]:
    """(the stored losses, the identifiability record, its verdict, the suggested fix) of one model."""
    if job.config.hidden:
        return (*_hidden_losses(figure), None)
    train, identity, linear = figure
    final_train, train_share = (float(v) for v in train)
    identity_train = float(_identity_error(job.train_data) if identity is None else identity)
    identifiability, fix = check_linearisation(job.config, *mean_linearisation(*linear))
    losses = {
        "train_one_step_error": final_train,
        "train_identity_one_step_error": identity_train,
        "train_one_step_share": train_share,
    }
    return losses, identifiability.to_json(), identifiability, fix


def _encode(job: _Job, results, figures, mesh) -> tuple[list[bytes], list[tuple]]:
    """Each trained model as a store object with its provenance; and (seed, provenance, verdict, fix)."""

    test = job.test_data
    # What could make a model differ from its plain single-seed run is recorded (and so changes its hash).
    extra: dict = {}
    if job.execution.vectorize:
        extra["ensemble"] = {"vectorized_with_seeds": list(job.seeds)}
    if mesh is not None and not job.ensemble and job.restarts is None:  # restarts' members: one per device
        extra["minibatch_split_over_devices"] = mesh.size
    if job.part is not None:
        extra["part"] = job.part
    if job.restarts is not None:
        extra["restarts"] = job.restarts
    base = _data_provenance(job)
    identity_test = None if test is None or job.config.hidden else float(_identity_error(test))
    blobs, made = [], []
    for s, result, figure in zip(job.seeds, results, figures):
        losses, checked, identifiability, fix = _stored_losses(job, figure)
        provenance = {
            **base,
            "training": dataclasses.replace(job.options, seed=s).to_json(),
            "losses": losses,
            "history": result.history,
            "identifiability": checked,
            **extra,
        }
        overflow = result.model.overflow_values()
        if overflow is not None:  # the learned top, in the data's units (store show prints it)
            provenance["overflow"] = overflow
        if result.refinement is not None:
            provenance["refinement"] = {"method": "lbfgs", **result.refinement}
        if result.start is not None:
            provenance["linear_start"] = result.start
        if result.selection is not None:
            provenance["validation"] = {
                "held_out": list(job.held_out),
                "horizon": validation_horizon(job),
                **result.selection,
            }
        if test is not None:
            provenance["test_sha256"] = test.content_hash()
            if job.config.hidden:  # the figures phctl rollout prints of the test records
                scored = hidden_metrics(result.model, test, x64=job.x64)
                provenance["losses"]["test_rollout_error"] = scored["rollout_error"]
                provenance["losses"]["test_simulation_rms"] = scored["simulation_rms"]
            else:
                provenance["losses"]["test_one_step_error"] = result.history[-1]["test_error"]
                provenance["losses"]["test_identity_one_step_error"] = identity_test
        blobs.append(encode_phnn(result.model, provenance))
        made.append((s, provenance, identifiability, fix))
    return blobs, made


@stored
def trained_report(model, error_data: tuple | Windows, identity_states, points, windows: Windows | None = None):
    """What is stored of a trained model, in one compiled program: its one-step error on the
    training data (``error_data``: (states, controls, dt), or windows of one transition), the
    identity predictor's on ``identity_states`` (None: not computed), the samples of
    (J, R, Hessian of H) at ``points`` that the identifiability check averages, and its error
    over ``windows`` (a quadratic model's check against its start; None: not computed). The
    one-step figures are (error, share): the share is :func:`phctl.metrics.one_step_share`, the
    same in any units."""
    if isinstance(error_data, Windows):  # windows of one transition: every transition once, no padding
        train = one_step_figures(model, *error_data.transitions())
    else:
        states, controls, dt = error_data
        train = one_step_figures(model, *flat_transitions(states, controls), dt)
    identity = None if identity_states is None else identity_one_step_error(identity_states)
    return train, identity, linear_samples(model, points), None if windows is None else window_error(model, windows)


def _identity_error(data: Trajectories) -> float:
    """The identity predictor's mean one-step error over the data's transitions (padding left out)."""
    if not data.ragged and data.mask is None:
        return float(identity_one_step_error(data.states))
    clean = data.clean_transitions()  # no padding, and no masked sample at either end
    x, xn = data.states[:, :-1][clean], data.states[:, 1:][clean]
    return float(np.mean(np.linalg.norm(xn - x, axis=-1)))


def _summarise(result: TrainResult, tested: bool, name: str | None, report: Reporter, *, general: bool) -> None:
    for m in result.models:
        losses = m.provenance["losses"]
        line = (
            f"seed {m.seed}: {m.hash[:12]}"
            if result.ensemble
            else f"trained {result.steps} steps in {result.seconds:.1f} s"
        )
        if "train_window_error" in losses:  # hidden coordinates: the error of simulation windows
            line += f"; train {losses['train_window_horizon']}-step window error {losses['train_window_error']:.3g}"
        else:
            line += f"; train one-step error {losses['train_one_step_error']:.3g}"
        if "train_one_step_share" in losses:
            line += f" (share {losses['train_one_step_share']:.3g})"
        if tested and "test_simulation_rms" in losses:
            rms = ", ".join(f"{v:.3g}" for v in losses["test_simulation_rms"])
            line += f", test simulation RMS {rms} (each record whole)"
        elif tested:
            line += f", test one-step error {losses['test_one_step_error']:.3g}"
        report.note(line + (f"; named {name}" if name and not result.ensemble else ""))
        start = m.provenance.get("linear_start")
        if start is not None and start.get("kept") == "start":
            report.note(start_kept_line(start, result.ensemble, m.seed))
        if "validation" in m.provenance:
            report.note(validation_line(m.provenance["validation"], result.ensemble, m.seed))
        if "restarts" in m.provenance:
            report.note(restarts_line(m.provenance["restarts"]))
    worst = max(result.models, key=lambda m: m.identifiability.free_directions)  # one line for an ensemble too
    if not worst.identifiability.identifiable:
        report.warn(identifiability_warning(worst.identifiability, worst.suggested_fix, general=general))
    if result.ensemble:
        names = [m.name for m in result.models]
        report.note(
            f"trained {len(result.models)} models of {result.steps} steps in {result.seconds:.1f} s in one program"
            + (f" on {result.devices} devices" if result.devices > 1 else "")
            + (f"; named {names[0]} .. {names[-1]}" if name else "")
        )
        if result.calibration is not None:
            report.note(calibration_line(result.calibration, result.calibrated_on or "held-out data"))
        report.note(
            f"ensemble {result.ensemble_hash[:12] if result.ensemble_hash else '?'} lists the {len(names)} members"
            + (f"; named {name}" if name else "")
        )


def restarts_line(restarts: dict) -> str:
    """The summary's line for a model kept of several restarts."""
    errors = ", ".join(
        f"{s}: {'not finite' if e is None else f'{e:.3g}'}"
        for s, e in zip(restarts["seeds"], restarts["validation_errors"])
    )
    return f"restarts: validation error by seed {errors}; stored seed {restarts['chosen']}'s model"


def start_kept_line(start: dict, ensemble: bool, seed: int) -> str:
    """The summary's line for a model that is its linear start, training having made it worse."""
    who = f"seed {seed}: " if ensemble else ""
    return (
        f"{who}stored the linear start, not the trained model: its {start['horizon']}-step window error on the "
        f"training data, {start['window_error_start']:.3g}, is lower than the trained model's, "
        f"{start['window_error_trained']:.3g} (Adam's steps made its rollouts worse; try --horizon K, a lower "
        "--lr, or --val-fraction; docs/quadratic.md)"
    )


def validation_line(validation: dict, ensemble: bool, seed: int) -> str:
    """One line: the best validation error, when it was reached, which model was stored, and any early stop."""
    who = f"seed {seed}: " if ensemble else ""
    line = (
        f"{who}validation error {validation['final_error']:.3g} at the end, best {validation['best_error']:.3g} "
        f"at step {validation['best_step']}; stored the {validation['keep']} model"
    )
    if validation["stopped_at"] is not None:
        line += (
            f"; stopped early at step {validation['stopped_at']} (no improvement in {validation['since']} validations)"
        )
    return line


def identifiability_warning(identifiability: Identifiability, fix: dict | None, *, general: bool = False) -> str:
    """One line: how many directions the energy is free in, and the options that would pin it
    (``general``: a learned J, which no narrower R or H pins)."""
    line = (
        f"the learned energy is not identifiable from this part's data: {identifiability.free_directions} "
        "free direction(s) of (H, R) fit it equally at first order, so composites built on it can be wrong"
    )
    if general:
        return line.replace("(H, R)", "(H, J, R)") + (
            "; with J learned (--structure general) one part's data cannot pin its energy: fit the coupling "
            "on the composite's data or learn the part inside it (--within; docs/general.md)"
        )
    if fix is None:
        return line + "; restrict R (--dissipation-on, --dissipation-diagonal) or H (--hamiltonian separable)"
    flags = " ".join(
        f"--{k.replace('_', '-')}" if v is True else f"--{k.replace('_', '-')} {v}" for k, v in fix.items()
    )
    return line + f"; retrain with {flags}"


def check_part_fits(part: AbstractPart, data, path, *, hidden: int = 0) -> None:
    """The data's dimensions must be the part's: its coordinates (with ``hidden`` ones, the
    part's first coordinates, the rest unmeasured) and, if the data have controls, its inputs."""
    if data.state_dim + hidden != part.state_dim:
        measured = part.state_dim - hidden
        if hidden and measured > 0:
            raise InvalidInputError(
                f"{path}: states have dimension {data.state_dim} but a {part.kind} with {hidden} hidden "
                f"coordinate{'s' if hidden > 1 else ''} measures its first {measured} "
                f"({', '.join(part.coordinates[:measured])}; hidden: {', '.join(part.coordinates[measured:])})"
            )
        raise InvalidInputError(
            f"{path}: states have dimension {data.state_dim} but a {part.kind} has {part.state_dim} "
            f"({', '.join(part.coordinates)})"
        )
    if data.controls is not None and data.control_dim != part.control_dim:
        raise InvalidInputError(
            f"{path}: controls have dimension {data.control_dim} but a {part.kind} takes {part.control_dim} "
            f"({', '.join(part.inputs) or 'no inputs'})"
        )

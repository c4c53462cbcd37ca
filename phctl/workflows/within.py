"""Learn one part inside an assembly: its PHNN from data of the whole machine, the other parts
frozen and the interconnection C known (``phctl train --within SYSTEM.toml --part NAME``).

The system file is the one ``compose --spec`` reads. Every part but the named one is known
(``known = true``) or a stored model (``model = "..."``), and every gain is given. The part is a
PHNN trained through the existing loop on the assembly's one-step (or K-step) loss, the
composite of the frozen parts, the part and C being the model whose only trainable leaves are
the part's (:class:`phctl.training.Assembly`). It is stored as an ordinary submodel.
"""

from __future__ import annotations

import dataclasses
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from .._runtime.digest import content_hash
from .._runtime.precision import as_compute_dtype, compute_dtype
from ..data import Trajectories, check_range
from ..errors import InvalidInputError, UsageError
from ..io.hdf5 import read_trajectories
from ..io.models import encode_ensemble, encode_phnn, object_header, put_named
from ..io.store import StorePath, open_store
from ..io.systemfile import PartsDescription, read_parts_file
from ..models import (
    Identifiability,
    ModelForm,
    check_linearisation,
    check_within,
    linear_samples,
    linearisation_points,
    mean_linearisation,
    units_of,
)
from ..report import QUIET, Reporter
from ..systems import AbstractPart, check_coupling, parse_subsystem
from ..training import (
    Assembly,
    Monitor,
    TrainOptions,
    Windows,
    assemble_with,
    assembly_filter,
    fit,
    init_model,
    linear_start,
    window_error,
)
from ._execution import Execution
from .common import check_new_name, load_parts, models_precision, refuse_mask
from .ensembles import object_hash, state_statistics
from .store import note_moves
from .training import (
    TrainedModel,
    TrainResult,
    check_train_request,
    compute_windows,
    fit_inputs,
    form_of_part,
    identifiability_warning,
    linear_start_windows,
    phnn_config,
    split_validation,
    trained_report,
    validation_line,
    with_units,
)

# Relative spread below which a coordinate of the part counts as not excited by the assembly's data.
NOT_EXCITED = 1e-9


@dataclasses.dataclass(frozen=True)
class _Setting:
    """What the system file says of the assembly, checked: the part to learn and the frozen rest."""

    description: PartsDescription
    position: int  # the part's place among the file's parts
    kind: AbstractPart  # the file's spec of the part (its coordinates and dimensions)
    offset: int  # its first state index in the assembly
    control_offset: int

    @property
    def name(self) -> str:
        return self.description.entries[self.position].name

    @property
    def states(self) -> slice:
        return slice(self.offset, self.offset + self.kind.state_dim)

    @property
    def controls(self) -> slice:
        return slice(self.control_offset, self.control_offset + self.kind.control_dim)


def train_within(
    data: str | os.PathLike,
    *,
    within: str | os.PathLike,
    part: str,
    form: ModelForm = ModelForm(),
    options: TrainOptions = TrainOptions(),
    execution: Execution = Execution(),
    structure_of: str | None = None,
    name: str | None = None,
    store: StorePath = None,
    x64: bool = False,
    val_fraction: float = 0.0,
    units: str = "auto",
    report: Reporter = QUIET,
) -> TrainResult:
    """Learn part ``part`` of the system file ``within`` from the assembly's trajectories ``data``.

    Arguments:
        data: trajectories of the whole assembly (HDF5), its state and inputs in the file's order.
        within: a system file of named parts (``compose --spec``'s): every part but ``part`` known
            or a stored model, every gain given.
        part: the name of the part to learn; its spec in the file gives its coordinates.
        form, options, structure_of, units, val_fraction, x64, name, store: as
            :func:`phctl.workflows.train` takes them, for the part. ``units`` standardise the
            part's networks by its own coordinates' slice of the data; the loss weighs every
            coordinate of the assembly by the data's spread.
        execution: only ``seeds`` (one model per seed, trained one after another, and the
            ensemble listing them) and ``eval_every``.

    Returns:
        A :class:`TrainResult` whose models' provenance records ``within``: the assembly data's
        hash, the file's, the frozen parts' hashes and the wiring.
    """
    _check_within_request(options, execution, val_fraction, form)
    ensemble = execution.seeds is not None
    seeds = list(execution.seeds) if execution.seeds is not None else [options.seed]
    names = [f"{name}-{s}" for s in seeds] if name is not None and ensemble else [name] * len(seeds)
    for n in {*names, name}:
        check_new_name(n)
    path = Path(within)
    setting = _setting(path, part, x64)
    kind = _part_kind(structure_of, setting, path)
    form = form_of_part(form, kind, None)
    st = open_store(store)
    resolved = _frozen_hashes(st, setting, path)
    with models_precision(x64, st, resolved, report) as wide:
        hashes, models = _frozen(st, setting)
        C = setting.description.wiring.coupling()
        check_coupling(C, tuple(m.state_dim for m in models))
        source = read_trajectories(data)
        refuse_mask(source, data, "train --within")
        _check_assembly_data(source, setting, data, path)
        check_range(source, data, wide)
        train_data, val_data, held_out = split_validation(source, val_fraction, data)
        _check_horizon(options, train_data)
        J = None if kind is None else kind.structure_matrix()
        form_config = phnn_config(form, setting.kind.state_dim, setting.kind.control_dim, custom=J is not None)
        _check_excited(source, setting, data)  # the last check: the notes come after every refusal
        _notes(source, setting, data, kind is None, report)
        config = with_units(
            form_config,
            _slice(train_data, setting),
            J,
            units,
            data,
            report,
        )
        scale = _error_scale(train_data)
        m = train_data.control_dim if train_data.controls is not None else sum(p.control_dim for p in models)
        job = _WithinJob(setting, models, C, config, J, scale, train_data, val_data, options, execution, wide, m)
        begun = time.perf_counter()
        trained = [_train_one(job, s, report) for s in seeds]
        elapsed = time.perf_counter() - begun
        base = _base_provenance(source, setting, kind, _record(path, setting, hashes))
        blobs, made = _encode(base, seeds, trained, options, held_out)
    if ensemble:
        provenance = {
            "seeds": seeds,
            "data_sha256": source.content_hash(),
            **state_statistics(_slice(train_data, setting)),
        }
        blobs = [*blobs, encode_ensemble([object_hash(b) for b in blobs], provenance)]
        names = [*names, name]
    digests = put_named(st, blobs, names)
    note_moves(st, report)
    stored = [TrainedModel(d, n, s, p, i, f) for d, n, (s, p, i, f) in zip(digests, names, made)]
    result = TrainResult(stored, options.steps, elapsed, 1, ensemble, digests[-1] if ensemble else None)
    _summarise(result, setting, trained, name, report)
    return result


def _check_within_request(options: TrainOptions, execution: Execution, val_fraction: float, form: ModelForm) -> None:
    """What ``train --within`` does not do, refused before anything is read."""
    check_train_request(options, execution, val_fraction)
    if form.hidden or form.hidden_samples is not None:
        raise UsageError(
            "within does not take hidden coordinates: the assembly's data record every part's state",
            param=("hidden", "within"),
        )
    if form.overflow:  # its start places the gate on the part's own recorded values, which within has not
        raise UsageError(
            "within does not take overflow: its gate is placed on the part's own recording; train the part "
            "alone with --overflow",
            param=("overflow", "within"),
        )
    if form.velocities and form.mass in (None, "diagonal"):
        raise UsageError(
            "within does not take velocities with a diagonal mass: C acts on the part's momenta "
            "(C grad H), so a velocity coordinate would need gains that carry its unknown mass; give --mass "
            "constant or configuration (composed in the part's momenta), or the part's momenta in the data",
            param=("velocities", "within"),
        )
    for given, what in (
        (options.refine, "refine"),
        (options.bootstrap, "bootstrap"),
        (execution.vectorize, "vectorize"),
        (execution.devices is not None, "devices"),
        (execution.distributed, "distributed"),
        (execution.checkpoint_every, "checkpoint_every"),
        (execution.resume, "resume"),
        (execution.restarts > 1, "restarts"),
    ):
        if given:
            raise UsageError(
                f"within trains on one device without checkpoints; leave out {what}", param=(what, "within")
            )


def _part_kind(structure_of: str | None, setting: _Setting, path: Path) -> AbstractPart | None:
    """The kind ``structure_of`` names, which must have the file's part's dimensions (None: not given)."""
    if structure_of is None:
        return None
    kind, own = parse_subsystem(structure_of), setting.kind
    if (kind.state_dim, kind.control_dim) != (own.state_dim, own.control_dim):
        raise InvalidInputError(
            f"{path}: part {setting.name!r} is a {own.kind} of {own.state_dim} coordinate(s) and {own.control_dim} "
            f"input(s); structure_of {structure_of!r} has {kind.state_dim} and {kind.control_dim}",
            param="structure_of",
        )
    return kind


def _frozen_hashes(st, setting: _Setting, path: Path) -> list[str]:
    """The frozen parts' models, resolved (a missing one: exit 4, before any work); each must be one submodel."""
    refs = list(
        dict.fromkeys(e.model for i, e in enumerate(setting.description.entries) if i != setting.position and e.model)
    )
    resolved = [st.resolve(r) for r in refs]
    for ref, digest in zip(refs, resolved):
        kind = object_header(st, digest).kind or "object of no kind"
        if kind not in ("phnn", "known"):
            raise InvalidInputError(
                f"{path}: model {ref!r} is {'an' if kind[0] in 'aeiou' else 'a'} {kind}; a frozen part is one "
                "submodel (of an ensemble, one of its members, NAME-SEED)"
            )
    return resolved


def _check_horizon(options: TrainOptions, data: Trajectories) -> None:
    """The horizon must fit the shortest trajectory (checked before any note or program)."""
    shortest = int(data.valid_lengths().min()) - 1
    if options.horizon[1] > shortest:
        raise UsageError(
            f"horizon {options.horizon[1]} is longer than the shortest trajectory ({shortest} transitions)",
            param="horizon",
        )


def _base_provenance(source: Trajectories, setting: _Setting, kind: AbstractPart | None, within: dict) -> dict:
    """What every seed's model records of the assembly's data, the part's kind and the wiring."""
    driven = source.driven_inputs()[setting.controls] if setting.kind.control_dim else np.zeros(0, bool)
    base = {
        "data_sha256": source.content_hash(),
        "data_shape": list(source.states.shape),
        "dt": source.dt,
        "saw_input": bool(np.any(driven)),
        "within": within,
    }
    if not source.uniform:
        base["sampling"] = "recorded times"
    if kind is not None:
        base["part"] = {**kind.describe(), "coordinates": list(kind.coordinates), "inputs": list(kind.inputs)}
    return base


def _encode(base: dict, seeds: list[int], trained: list[_One], options: TrainOptions, held_out: tuple):
    """Each seed's part as a store object; and (seed, provenance, verdict, fix) per seed."""
    blobs, made = [], []
    for s, one in zip(seeds, trained):
        provenance = {**base, "training": dataclasses.replace(options, seed=s).to_json(), **one.provenance}
        if held_out:
            provenance["validation"] = {**provenance.get("validation", {}), "held_out": list(held_out)}
        blobs.append(encode_phnn(one.part, provenance))
        made.append((s, provenance, one.within, one.fix))
    return blobs, made


def _setting(path: Path, part: str, x64: bool) -> _Setting:
    """The system file, checked for learning ``part`` inside it (every problem one InvalidInputError)."""
    description = read_parts_file(path, x64=x64)
    wiring = description.wiring
    names = [e.name for e in description.entries]
    if part not in names:
        raise InvalidInputError(f"{path}: part {part!r} is not among its parts: {', '.join(names)}", param="part")
    if wiring.unknown:
        raise InvalidInputError(
            f'{path}: connection {wiring.unknown[0].label} has gain = "fit"; learning a part inside an assembly '
            "needs every gain: fit them first with phctl fit-coupling --spec (with a model of the part), "
            "then give the fitted gains here"
        )
    position = names.index(part)
    for i, entry in enumerate(description.entries):
        if i != position and not entry.known and entry.model is None:
            raise InvalidInputError(
                f"{path}: part {entry.name!r} is neither known nor a stored model; within learns one part "
                f'({part}): give {entry.name} known = true or model = "NAME"'
            )
    i = position
    kinds = wiring.parts
    return _Setting(
        description,
        i,
        kinds[i],
        wiring.offsets[i],
        int(sum(p.control_dim for p in kinds[:i])),
    )


def _frozen(st, setting: _Setting) -> tuple[list[str | None], list]:
    """The hashes and models of the assembly's parts (a stored model, or the kind where known),
    the learned part's place holding its kind (replaced by the PHNN) and None for its hash."""
    entries = list(setting.description.entries)
    entries[setting.position] = dataclasses.replace(entries[setting.position], known=True, model=None)
    hashes, models, _ = load_parts(st, dataclasses.replace(setting.description, entries=entries))
    out: list[str | None] = list(hashes)
    out[setting.position] = None
    return out, models


def _check_assembly_data(source: Trajectories, setting: _Setting, data, path: Path) -> None:
    wiring = setting.description.wiring
    inputs = len(wiring.inputs)
    if source.state_dim != wiring.state_dim:
        raise InvalidInputError(
            f"{data}: states have dimension {source.state_dim} but the parts of {path} have "
            f"{wiring.state_dim} coordinates ({_listed(wiring.coordinates)})"
        )
    if source.controls is not None and source.control_dim != inputs:
        raise InvalidInputError(
            f"{data}: controls have dimension {source.control_dim} but the parts of {path} take {inputs} "
            f"input(s) ({_listed(wiring.inputs) or 'none'})"
        )


def _listed(names: list[str], at_most: int = 8) -> str:
    return ", ".join(names[:at_most]) + (f", ... ({len(names)} in all)" if len(names) > at_most else "")


def _spread(states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Each coordinate's standard deviation over ``states`` [S, n], and whether it varies at all
    (relative to its size: float rounding of a constant is no excitation)."""
    std = states.std(0)
    return std, std > NOT_EXCITED * np.maximum(1.0, np.abs(states).max(0))


def _still(source: Trajectories, setting: _Setting) -> tuple[list[str], list[str]]:
    """The part's coordinates (``part.coordinate``), and those that do not vary in the data."""
    _, moving = _spread(source.valid_states()[:, setting.states])
    coordinates = [f"{setting.name}.{c}" for c in setting.kind.coordinates]
    return coordinates, [c for c, v in zip(coordinates, moving) if not v]


def _check_excited(source: Trajectories, setting: _Setting, data) -> None:
    """The part's coordinates must vary in the assembly's data: none that does leaves nothing to learn."""
    coordinates, still = _still(source, setting)
    if len(still) == len(coordinates):
        raise InvalidInputError(
            f"{data}: part {setting.name}'s coordinates ({', '.join(coordinates)}) do not vary in these data: "
            "the assembly's data determine nothing of it; record runs that move it"
        )


def _notes(source: Trajectories, setting: _Setting, data, default_form: bool, report: Reporter) -> None:
    """What the user should know before training: the file's own entry for the part left aside,
    the default form, inputs the data never drive, coordinates that never move (each: what of
    the part the assembly's data cannot determine)."""
    entry = setting.description.entries[setting.position]
    if entry.known or entry.model is not None:
        what = "known = true" if entry.known else f"model = {entry.model!r}"
        report.note(f"part {setting.name}'s {what} in the system file is left aside: it is learned here")
    if default_form:
        report.note(
            f"part {setting.name} is trained with the PHNN's default form; --structure-of {setting.kind.kind}:... "
            "gives its kind's J and a form whose energy is identifiable"
        )
    _, still = _still(source, setting)
    if setting.kind.control_dim and not np.any(source.driven_inputs()[setting.controls]):
        report.note(
            f"{data}: part {setting.name}'s inputs ({', '.join(setting.kind.inputs)}) are not driven in these data: "
            "its G stays zero, so an input applied to it in another assembly will have no effect"
        )
    if still:
        report.note(
            f"{data}: {', '.join(still)} do(es) not vary in these data: the learned part is determined only "
            "where its coordinates move, not along those"
        )


def _slice(data: Trajectories, setting: _Setting) -> Trajectories:
    """The part's own coordinates and inputs of the assembly's trajectories (its units come from them)."""
    controls = None if data.controls is None or not setting.kind.control_dim else data.controls[..., setting.controls]
    return dataclasses.replace(data, states=data.states[..., setting.states], controls=controls, states_clean=None)


def _error_scale(data: Trajectories) -> np.ndarray:
    """The loss's weight per assembly coordinate: its spread in the training data (1 where it does not vary)."""
    std, moving = _spread(data.valid_states())
    return np.where(moving, std, 1.0)


@dataclasses.dataclass(frozen=True)
class _WithinJob:
    setting: _Setting
    models: list
    C: Any
    config: Any
    J: np.ndarray | None
    scale: np.ndarray
    train_data: Trajectories
    val_data: Trajectories | None
    options: TrainOptions
    execution: Execution
    x64: bool
    control_dim: int  # the assembly's inputs


@dataclasses.dataclass(frozen=True)
class _One:
    """One seed's learned part, its provenance's own entries and its identifiability verdicts."""

    part: Any
    provenance: dict
    within: Identifiability
    alone: Identifiability
    fix: dict | None
    seconds: float


def _train_one(job: _WithinJob, seed: int, report: Reporter) -> _One:
    """Learn the part from one seed: its linear start inside the assembly, Adam on the assembly's
    loss, then the stored figures."""
    options = dataclasses.replace(job.options, seed=seed)
    m, setting = job.control_dim, job.setting
    phnn = init_model(job.config, seed, J=job.J)
    assembly = assemble_with(job.models, setting.position, phnn, job.C, job.scale)
    start_windows = linear_start_windows(job.train_data, m, job.x64) if job.config.quadratic else None
    if start_windows is not None:
        assembly = assembly.with_part(linear_start(phnn, start_windows, within=assembly))
    started = assembly
    validate: Callable | None = None
    if job.val_data is not None:
        horizon = options.horizon[1]
        val_windows = compute_windows(job.val_data, m, job.x64, horizon, stride=horizon)

        def val_error(model):
            return window_error(model, val_windows)

        validate = val_error
    training_data = fit_inputs(job.train_data, options, m, job.x64)
    begun = time.perf_counter()
    with report.progress("training", options.steps) as on_block:
        monitor = Monitor(eval_every=job.execution.eval_every, validate=validate, on_block=on_block)
        result = fit(
            assembly, training_data, job.train_data.dt, options, monitor=monitor, trainable=assembly_filter(assembly)
        )
    seconds = time.perf_counter() - begun
    trained: Assembly = result.model
    inputs = _report_inputs(job, start_windows)
    figures = trained_report(trained, *inputs)
    provenance: dict = {"history": result.history}
    if start_windows is not None:
        start = trained_report(started, *inputs)
        before, after = float(np.asarray(start[3])), float(np.asarray(figures[3]))
        kept = "trained" if after <= before else "start"
        provenance["linear_start"] = {
            "horizon": start_windows.horizon,
            "window_error_start": before,
            "window_error_trained": after,
            "kept": kept,
            "fitted_in": "the assembly",
        }
        if kept == "start":
            trained, figures = started, start
    (error, share), identity, linear = figures[0], figures[1], figures[2]
    part = trained.part
    config = dataclasses.replace(part.config, units=units_of(part))
    within, fix = check_within(config, *mean_linearisation(*linear), setting.offset, job.scale)
    points = linearisation_points(job.train_data.states[..., setting.states], setting.kind.state_dim)
    alone, _ = check_linearisation(
        config, *mean_linearisation(*linear_samples(part, points.astype(compute_dtype(job.x64))))
    )
    provenance.update(
        losses={
            "train_assembly_one_step_error": float(error),
            "train_assembly_identity_one_step_error": float(identity) if identity is not None else None,
            "train_assembly_one_step_share": float(share),
        },
        identifiability={**within.to_json(), "given": "the frozen parts and C"},
        identifiability_alone=alone.to_json(),
    )
    if result.selection is not None:
        provenance["validation"] = {"horizon": options.horizon[1], **result.selection}
    return _One(part, provenance, within, alone, fix, seconds)


def _report_inputs(job: _WithinJob, start: Windows | None) -> tuple:
    """:func:`phctl.workflows.training.trained_report`'s inputs for the assembly's training data."""
    data, n = job.train_data, job.setting.description.wiring.state_dim
    if data.uniform and not data.ragged:
        states, controls = as_compute_dtype(data.states, data.controls_or_zeros(job.control_dim), x64=job.x64)
        error_data: Any = (states, controls, np.asarray(data.dt, states.dtype))
    else:
        error_data = compute_windows(data, job.control_dim, job.x64, 1)
    points = linearisation_points(data.states, n).astype(compute_dtype(job.x64))
    return error_data, None if data.ragged else data.states, points, start


def _record(path: Path, setting: _Setting, hashes: list[str | None]) -> dict:
    """What the stored part records of the assembly it was learned in."""
    wiring = setting.description.wiring
    return {
        "part": setting.name,
        "system_sha256": content_hash(path.read_bytes()),
        "parts": [
            {**d, "spec": e.spec, **({"hash": h} if h is not None else {}), **({"known": True} if e.known else {})}
            for d, e, h in zip(wiring.describe(), setting.description.entries, hashes)
            if d["name"] != setting.name
        ],
        "connections": [{"a": c.a, "b": c.b, "gain": c.gain} for c in wiring.connections],
    }


def _summarise(result: TrainResult, setting: _Setting, trained: list[_One], name: str | None, report: Reporter) -> None:
    for model, one in zip(result.models, trained):
        losses = model.provenance["losses"]
        who = f"seed {model.seed}: {model.hash[:12]}; " if result.ensemble else ""
        report.note(
            f"{who}learned part {setting.name} inside the assembly: {result.steps} steps in {one.seconds:.1f} s; "
            f"assembly one-step error {losses['train_assembly_one_step_error']:.3g} "
            f"(share {losses['train_assembly_one_step_share']:.3g})"
            + (f"; named {name}" if name and not result.ensemble else "")
        )
        if "validation" in model.provenance and "best_error" in model.provenance["validation"]:
            report.note(validation_line(model.provenance["validation"], result.ensemble, model.seed))
    worst = max(trained, key=lambda one: one.within.free_directions)
    velocities = trained[0].part.config.velocities
    report.note(
        f"identifiability of {setting.name} given the frozen parts and C: {worst.within.free_directions} free "
        f"direction(s) of (H, R) of {worst.within.unknowns}; from its own data alone it would be "
        f"{worst.alone.free_directions}" + (" and the common scale of H, M and R" if velocities else "")
    )
    if velocities:
        report.note(
            f"velocities inside the assembly: the frozen parts' energies and C fix the scale of {setting.name}'s "
            "H, mass M and R, which its own data would leave free (M in the frozen parts' units)"
        )
    if not worst.within.identifiable:
        report.warn(
            identifiability_warning(worst.within, worst.fix).replace(
                "from this part's data", f"from this assembly's data (part {setting.name})"
            )
        )
    if result.ensemble:
        report.note(
            f"ensemble {result.ensemble_hash[:12] if result.ensemble_hash else '?'} lists the "
            f"{len(result.models)} members" + (f"; named {name}" if name else "")
        )

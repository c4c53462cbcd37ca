"""Fit the composition term from a few composite transitions (paper 5.2), and store the composite."""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path
from typing import Any

import numpy as np

from .._runtime.precision import as_compute_dtype
from ..coupling import (
    chain_mask,
    check_method,
    coupling_scale,
    estimate_coupling,
    fit_gains,
    fit_state_coupling,
    state_coupling_units,
)
from ..data import check_range, sample_transitions, sample_windows, window_transitions
from ..errors import InvalidInputError, UsageError
from ..io.couplings import load_matrix, save_coupling
from ..io.hdf5 import read_trajectories
from ..io.models import load_models, store_composite, store_composite_ensemble
from ..io.paths import refuse_overwriting_inputs
from ..io.store import StorePath, open_store
from ..io.systemfile import read_parts_file
from ..models import units_of
from ..report import QUIET, Reporter
from ..systems import Composite
from ..training import TrainOptions, Windows, make_windows
from .common import (
    check_data_matches,
    check_new_name,
    check_output_path,
    driven_subsystems,
    learned_hashes,
    load_parts,
    models_precision,
    outside_order_one,
    refuse_mask,
    warn_idle_inputs,
)
from .ensembles import Resolution, ensemble_note, member_refs, part_ensembles, parts_calibration, with_models
from .store import note_moves


@dataclasses.dataclass(frozen=True)
class StateDependent:
    """Learn C_phi(x), an MLP of the composite state, by Adam with the submodels frozen."""

    steps: int = 5000
    learning_rate: float = 1e-3
    width: int = 32
    depth: int = 2

    def __post_init__(self):
        for field, least in (("steps", 1), ("width", 1), ("depth", 0)):
            if getattr(self, field) < least:
                raise UsageError(f"{field} must be >= {least}, got {getattr(self, field)}", param=field)
        if not (self.learning_rate > 0 and np.isfinite(self.learning_rate)):
            raise UsageError(
                f"learning_rate must be a finite number > 0, got {self.learning_rate}", param="learning_rate"
            )


@dataclasses.dataclass(frozen=True)
class FitCouplingResult:
    hash: str
    C: np.ndarray | None  # the fitted constant C (None for a state-dependent term)
    transitions: int
    gains: dict[str, float] = dataclasses.field(default_factory=dict)  # a parts file's fitted gains, by connection
    # For ensembles: the composites (one per member), and each gain's (or C entry's) standard
    # deviation across members; ``gains`` and ``C`` are then the members' means.
    members: list[str] | None = None
    gain_spread: dict[str, float] = dataclasses.field(default_factory=dict)


def fit_coupling(
    refs: list[str] | None,
    data: str | os.PathLike,
    *,
    spec: str | os.PathLike | None = None,
    transitions: int | None = None,
    seed: int = 0,
    mask: str | os.PathLike | np.ndarray | None = None,
    chain: bool = False,
    method: str = "rk4",
    state_dependent: StateDependent | None = None,
    out: str | os.PathLike | None = None,
    name: str | None = None,
    store: StorePath = None,
    x64: bool = False,
    horizon: int = 1,
    report: Reporter = QUIET,
) -> FitCouplingResult:
    """Fit C (or C_phi(x)) to transitions of composite data; store the composite.

    Arguments:
        refs: the submodels, in the order of the composite state.
        spec: instead of refs, a system file of named parts: only its ``gain = "fit"``
            connections are fitted, every other entry of C stays as the file says (fewer
            unknowns, so fewer transitions and a more accurate fit).
        data: composite trajectories to draw transitions from.
        transitions: how many, drawn uniformly from all trajectories (default 4; all of
            them for a state-dependent term).
        seed: seed of the draw (and of C_phi's initialisation).
        mask: k x k 0/1 matrix (array or .npy path): which subsystem pairs may couple.
        chain: only neighbours i, i+1 may couple.
        method: "rk4" (least squares refined by Gauss-Newton on the RK4 step) or "euler"
            (the paper's least squares).
        state_dependent: learn C_phi(x) with these options instead of a constant C.
        out: also write the constant C here (.npy dense, .npz sparse).
        horizon: draw windows of this many steps instead of transitions (``transitions``
            counts the windows); the least-squares start uses every transition inside
            them, and "rk4" refines C on their K-step rollout (for noisy data). With
            ``state_dependent``, C_phi(x) is trained on the K-step loss (over every window
            unless ``transitions`` is given).

    Returns:
        A :class:`FitCouplingResult`.
    """
    refuse_overwriting_inputs({"out": out}, {"data": data, "spec": spec, "mask": mask})
    description = _check_request(
        refs, spec, name=name, out=out, mask=mask, chain=chain, method=method, state_dependent=state_dependent,
        horizon=horizon, x64=x64,
    )  # fmt: skip
    options = None
    if state_dependent is not None:
        options = TrainOptions(steps=state_dependent.steps, learning_rate=state_dependent.learning_rate, seed=seed)
    st = open_store(store)
    parts = _resolve_parts(st, refs, description)
    if parts.ensemble and description is not None and out is not None:
        raise UsageError("with ensembles, fit-coupling stores a C per member; leave out out", param="out")
    if parts.ensemble and (state_dependent is not None or out is not None):
        raise UsageError(
            "with ensembles, fit-coupling fits a constant C per member; leave out state_dependent and out",
            param=("state_dependent", "out"),
        )
    block_mask = None if description is not None else chain_mask(len(parts.refs)) if chain else _mask(mask)
    draw = _Draw(4 if transitions is None else transitions, horizon, seed, method)
    with models_precision(x64, st, parts.resolved, report) as wide:
        loaded = parts.load(st)
        _refuse_linkages(loaded)
        traj = _composite_data(st, loaded[0], data, description, wide, report)
        if state_dependent is not None and options is not None:
            return _fit_state_dependent(
                st, loaded[0], traj, state_dependent, options, transitions, draw, block_mask, name, wide, report
            )
        stored = _fit_constant(st, parts, loaded, traj, draw, block_mask, out, name, wide)
    return _fitted_result(st, parts, stored, name, report)


@dataclasses.dataclass(frozen=True)
class _Stored:
    """A constant fit, stored: the object's hash, each member's fit, from how many transitions,
    and for an ensemble its composites and calibration (with the ensembles that have none)."""

    hash: str
    fits: list[_Fitted]
    count: int
    composites: list[str] | None = None
    calibration: dict | None = None
    uncalibrated: list[str] = dataclasses.field(default_factory=list)


def _composite_data(st, member: _Member, data, description, wide: bool, report: Reporter):
    """The composite trajectories, checked against member 0's models (a parts file's known C
    included) and the dtype's range; warns of a submodel that never saw the inputs driven here."""
    models = member.models
    traj = read_trajectories(data)
    refuse_mask(traj, data, "fit-coupling")
    nc = sum(model.state_dim for model in models)
    check_data_matches(
        Composite(models, np.zeros((nc, nc)) if description is None else description.wiring.coupling()), traj, data
    )
    check_range(traj, data, wide)
    learned = member.hashes if description is None else learned_hashes(member.hashes, description)
    warn_idle_inputs(st, learned, driven_subsystems(traj, tuple(model.control_dim for model in models)), report)
    return traj


def _fit_constant(st, parts: _Parts, loaded: list[_Member], traj, draw: _Draw, block_mask, out, name, wide) -> _Stored:
    """C (or a parts file's gains) per member from the same transitions; the composite (an
    ensemble of them, where a part is an ensemble) stored."""
    description, models = parts.description, loaded[0].models
    sample = _draw(traj, sum(model.control_dim for model in models), draw, wide)
    count = int(sample.x.shape[0])
    provenance = {
        **_provenance(traj, count, draw.seed, block_mask, wide, draw.horizon),
        "coupling_source": "fit",
        "method": draw.method,
    }
    if description is None and not parts.ensemble and draw.horizon == 1 and sample.windows is not None:
        provenance["sampling"] = "recorded times"  # (a single model's record only, as it always was)
    if description is not None:
        provenance["parts"] = description.wiring.describe()
    scale = coupling_scale(models, traj.valid_states())  # the members' fallbacks (constant coordinates) alike
    base = None if description is None else description.wiring.coupling()
    fits = [_fit_member(member.models, sample, draw, block_mask, base, description, scale) for member in loaded]
    if not parts.ensemble:
        (fitted,) = fits
        if description is not None:
            provenance["fitted_gains"] = fitted.gains
        if out is not None:
            save_coupling(out, fitted.C)
        return _Stored(
            store_composite(st, loaded[0].hashes, fitted.C, provenance, name, objects=loaded[0].objects), fits, count
        )
    dims = [model.state_dim for model in models]
    couplings = [fit.C if description is not None else np.asarray(fit.C) for fit in fits]
    calibration, uncalibrated = parts_calibration(parts.resolution, list(parts.refs), dims, couplings)
    digest, composites = store_composite_ensemble(
        st,
        [member.hashes for member in loaded],
        couplings,
        provenance,
        name,
        ensemble={"calibration": calibration, "part_ensembles": part_ensembles(parts.resolution, list(parts.refs))},
        own=None if description is None else [{"fitted_gains": fit.gains} for fit in fits],
        objects=loaded[0].objects,
    )
    return _Stored(digest, fits, count, composites, calibration, uncalibrated)


def _fitted_result(st, parts: _Parts, stored: _Stored, name: str | None, report: Reporter) -> FitCouplingResult:
    """What the fit says (C or the gains; for an ensemble their means and spread), and returns."""
    fits, count, gains = stored.fits, stored.count, parts.description is not None
    if not parts.ensemble:
        (fitted,) = fits
        _note_fit(report, fitted, gains, count, name)
        note_moves(st, report)
        if gains:
            return FitCouplingResult(stored.hash, np.asarray(fitted.C.to_dense(), np.float64), count, fitted.gains)
        return FitCouplingResult(stored.hash, np.asarray(fitted.C), count)
    if gains:
        labels = list(fits[0].gains)
        mean = {label: float(np.mean([fit.gains[label] for fit in fits])) for label in labels}
        spread = {label: float(np.std([fit.gains[label] for fit in fits])) for label in labels}
        C = np.mean([np.asarray(fit.C.to_dense(), np.float64) for fit in fits], axis=0)
    else:
        stacked = np.stack([np.asarray(fit.C) for fit in fits])
        rows, cols = np.nonzero(np.triu(np.any(stacked != 0, axis=0)))
        mean = {f"C[{i},{j}]": float(stacked[:, i, j].mean()) for i, j in zip(rows, cols)}
        spread = {f"C[{i},{j}]": float(stacked[:, i, j].std()) for i, j in zip(rows, cols)}
        C = stacked.mean(0)
    _note_spread(report, mean, spread, len(fits), count)
    ensemble_note(report, len(fits), stored.calibration, stored.uncalibrated)
    note_moves(st, report)
    return FitCouplingResult(stored.hash, C, count, mean, stored.composites, spread)


def _refuse_linkages(loaded) -> None:
    """fit-coupling's least squares is linear in C h; a linkage part couples through T C T^T h."""
    for member in loaded:
        for digest, model in zip(member.hashes, member.models):
            if model.transforms_coupling:
                raise InvalidInputError(
                    f"submodel {digest[:12]} has a full mass (--mass constant or configuration), which couples "
                    "through T(x) C T(x)^T; fit-coupling cannot fit C for it yet: compose it with a known C "
                    "(docs/linkages.md)"
                )


@dataclasses.dataclass(frozen=True)
class _Member:
    """One member's submodels, loaded: their hashes (a parts file's known parts included), the
    models, and the known parts' objects (written with the composite)."""

    hashes: list[str]
    models: list
    objects: list[bytes]


@dataclasses.dataclass(frozen=True)
class _Parts:
    """The submodels of a fit, resolved once. ``refs``: per subsystem, the model as given (None:
    a parts file's known part); ``members``: per member, the hashes of the learned ones, in
    order (:func:`phctl.workflows.ensembles.member_refs`; a single model is shared by every
    member, and a fit of single models is an ensemble of one); ``resolution``: each distinct
    ref's hash and header."""

    refs: tuple[str | None, ...]
    members: tuple[tuple[str, ...], ...]
    ensemble: bool  # whether a part is an ensemble (the composite then is one)
    resolution: Resolution
    description: Any = None  # the parts file's, or None for refs

    @property
    def resolved(self) -> list[str]:
        """Each distinct ref's hash (what sets the precision)."""
        return list(self.resolution.hashes.values())

    def load(self, st) -> list[_Member]:
        """Each member's models (in the precision of the enclosing :func:`models_precision`)."""
        if self.description is None:
            return [_Member(*load_models(st, list(member)), []) for member in self.members]
        if not self.ensemble:  # the file's own models (load_parts names a part without one)
            return [_Member(*load_parts(st, self.description))]
        return [_Member(*load_parts(st, with_models(self.description, list(member)))) for member in self.members]


def _resolve_parts(st, refs: list[str] | None, description) -> _Parts:
    if description is None:
        assert refs is not None  # _check_request refuses a fit without them
        given: list[str] = list(refs)
        part_refs: list[str | None] = list(refs)
    else:
        given = [e.model for e in description.entries if e.model is not None]
        part_refs = [None if e.known else e.model for e in description.entries]
    resolution = Resolution.of(st, given)
    per_member = member_refs(st, resolution, given) if given else None
    if per_member is None:
        members = () if description is not None else (tuple(resolution.hashes[r] for r in given),)
        return _Parts(tuple(part_refs), members, False, resolution, description)
    return _Parts(tuple(part_refs), tuple(tuple(m) for m in per_member), True, resolution, description)


@dataclasses.dataclass(frozen=True)
class _Fitted:
    """One member's fit: its C (dense, or a parts file's SparseCoupling) and, for a parts file,
    its gains by connection."""

    C: Any
    gains: dict[str, float]


def _fit_member(models, sample: _Sample, draw: _Draw, block_mask, base, description, scale) -> _Fitted:
    """C (refs) or a parts file's gains fitted to ``sample`` with these models."""
    x, u, xn, dt, windows = sample.x, sample.u, sample.x_next, sample.dt, sample.windows
    if description is None:
        C = estimate_coupling(models, x, u, xn, dt, block_mask, draw.method, windows=windows, scale=scale)
        return _Fitted(C, {})
    wiring = description.wiring
    unknown = [(wiring.index(c.a), wiring.index(c.b)) for c in wiring.unknown]
    values = np.asarray(
        fit_gains(models, x, u, xn, dt, base, unknown, draw.method, windows=windows, scale=scale), np.float64
    )
    gains = {c.label: float(v) for c, v in zip(wiring.unknown, values)}
    return _Fitted(wiring.coupling(gains), gains)


def _note_fit(report: Reporter, fitted: _Fitted, parts: bool, count: int, name: str | None) -> None:
    if parts:
        for label, value in fitted.gains.items():
            report.note(f"fitted gain {label} = {value:.6g}")
        report.note(
            f"fitted {len(fitted.gains)} gain(s) from {count} transition(s)" + (f"; named {name}" if name else "")
        )
        return
    C, nc = fitted.C, int(fitted.C.shape[0])
    with np.printoptions(precision=4, suppress=True, linewidth=120):
        report.note(
            f"fitted C from {count} transitions:\n{C}"
            if nc <= 8
            else f"fitted C ({nc}x{nc}) from {count} transitions; largest entry {np.max(np.abs(C)):.4g}"
        )


def _fit_state_dependent(
    st,
    member: _Member,
    traj,
    state_dependent: StateDependent,
    options: TrainOptions,
    transitions,
    draw: _Draw,
    block_mask,
    name,
    wide,
    report,
) -> FitCouplingResult:
    """C_phi(x) by Adam with the submodels frozen, from every transition (or ``transitions`` drawn)."""
    models, horizon, seed = member.models, draw.horizon, draw.seed
    nc, m = sum(model.state_dim for model in models), sum(model.control_dim for model in models)
    windows = None
    if transitions is None:
        learn_from, dt = _all_data(traj, m, horizon, wide)
        count = int(learn_from[0].shape[0]) if isinstance(learn_from, tuple) else learn_from.count * horizon
    else:
        sample = _draw(traj, m, draw, wide)
        dt, windows = sample.dt, sample.windows
        learn_from = (sample.x, sample.u, sample.x_next) if windows is None else Windows.of(*windows)
        count = int(sample.x.shape[0])
    provenance = _provenance(traj, count, seed, block_mask, wide, horizon)
    if horizon == 1 and (windows is not None or isinstance(learn_from, Windows)):
        provenance["sampling"] = "recorded times"
    units = _state_coupling_units(models, traj.valid_states())
    if units is not None:
        report.note("C_phi(x) sees the composite state standardised (its units are stored with it)")
    with report.progress("training", options.steps) as on_block:
        composite = fit_state_coupling(
            models,
            learn_from,
            dt if isinstance(learn_from, tuple) else None,
            block_mask,
            options=options,
            width=state_dependent.width,
            depth=state_dependent.depth,
            on_block=on_block,
            units=units,
        )
    provenance.update(coupling_source="fit", method="state-dependent", training=options.to_json())
    digest = store_composite(st, member.hashes, np.zeros((nc, nc)), provenance, name, composite.state_coupling)
    report.note(f"fitted a state-dependent C_phi(x) from {count} transitions" + (f"; named {name}" if name else ""))
    note_moves(st, report)
    return FitCouplingResult(digest, None, count)


def _provenance(traj, count: int, seed: int, block_mask, wide: bool, horizon: int) -> dict:
    return {
        "data_sha256": traj.content_hash(),
        "transitions": count,
        "seed": seed,
        "mask": None if block_mask is None else np.asarray(block_mask, int).tolist(),
        **({"dtype": "float64"} if wide else {}),  # the precision of the fit (float32 fits keep their hashes)
        **({"horizon": horizon} if horizon > 1 else {}),
    }


@dataclasses.dataclass(frozen=True)
class _Draw:
    """What is drawn from the composite data, and how C is fitted to it."""

    transitions: int
    horizon: int
    seed: int
    method: str


def _note_spread(report: Reporter, mean: dict, spread: dict, members: int, count: int) -> None:
    shown = list(mean.items())[:12]
    for label, value in shown:
        report.note(f"{label} = {value:.6g} +- {spread[label]:.2g} (mean +- std over {members} members)")
    if len(mean) > len(shown):
        report.note(f"... and {len(mean) - len(shown)} more entries")
    report.note(f"fitted C per member from {count} transition(s)")


def _check_request(
    refs: list[str] | None, spec, *, name, out, mask, chain, method, state_dependent, horizon: int, x64: bool
):
    """Refuses a fit that cannot be made, before the data or the store are read; returns the
    parts file's description (None for refs)."""
    if horizon < 1:
        raise UsageError(f"horizon must be >= 1, got {horizon}", param="horizon")
    if spec is not None:
        if refs or mask is not None or chain or state_dependent is not None:
            raise UsageError(
                "give spec, or refs (with mask, chain or state_dependent), not both", param=("spec", "refs")
            )
        _check_outputs(name, out, method)
        description = read_parts_file(Path(spec), x64=x64)
        if not description.wiring.unknown:
            raise InvalidInputError(f'{spec}: no connection has gain = "fit"; compose it with phctl compose --spec')
        return description
    if not refs:
        raise UsageError("give refs (the submodels) or spec FILE.toml", param=("refs", "spec"))
    check_new_name(name)
    check_output_path(out, (".npy", ".npz"))
    if mask is not None and chain:
        raise UsageError("give mask or chain, not both", param=("mask", "chain"))
    check_method(method)
    if state_dependent is not None and out is not None:
        raise UsageError("out writes a constant C; a state-dependent term lives in the store only", param="out")
    return None


def _check_outputs(name, out, method: str) -> None:
    """A parts file's fit: its name, its output and its method, before anything is read."""
    check_new_name(name)
    check_output_path(out, (".npy", ".npz"))
    check_method(method)


def _mask(mask) -> np.ndarray | None:
    """Which subsystem pairs may couple: None (all), or a k x k boolean matrix from an array or .npy."""
    if mask is None:
        return None
    return (mask if isinstance(mask, np.ndarray) else load_matrix(mask, "mask")) != 0


def _state_coupling_units(models, states):
    """The units C_phi(x) is fitted in (:func:`phctl.coupling.state_coupling_units`) where a
    submodel has units or the data are far from order one (the rule of ``train --units auto``,
    so that the paper's composites fit as they always did); else None: the state as it is."""
    far = outside_order_one(np.sqrt(np.mean(np.square(states), axis=0)))
    if not far and all(units_of(m) is None for m in models):
        return None
    return state_coupling_units(models, states)


def _all_data(traj, m: int, horizon: int, wide: bool):
    """(data, dt) of every transition (the one-step loss) for uniform data and one step; else
    every window of the horizon, each transition over its own step (dt None)."""
    if traj.uniform and horizon == 1:
        return tuple(as_compute_dtype(*traj.transitions(m), x64=wide)), traj.dt
    states, controls, steps = as_compute_dtype(traj.states, traj.controls_or_zeros(m), traj.step_sizes(), x64=wide)
    return make_windows(states, controls, steps, traj.lengths, horizon), None


@dataclasses.dataclass(frozen=True)
class _Sample:
    """What a constant C is fitted to, in the compute dtype: transitions (x, u, x') over ``dt``
    (a step per transition where the data are windows), and the windows (None: transitions
    of uniformly sampled data)."""

    x: Any
    u: Any
    x_next: Any
    dt: Any
    windows: tuple | None


def _draw(traj, m: int, draw: _Draw, wide: bool) -> _Sample:
    """``draw.transitions`` transitions of uniformly sampled data (windows None), else as many
    windows of ``draw.horizon`` steps, each transition with its own dt, and the transitions inside them."""
    count, horizon, seed = draw.transitions, draw.horizon, draw.seed
    if horizon == 1 and traj.uniform and not traj.ragged:
        x, u, xn = sample_transitions(traj.states, traj.controls_or_zeros(m), count, seed)
        x, u, xn = as_compute_dtype(x, u, xn, x64=wide)
        return _Sample(x, u, xn, traj.dt, None)
    windows = sample_windows(
        traj.states, traj.controls_or_zeros(m), traj.step_sizes(), traj.lengths, count, horizon, seed
    )
    windows = tuple(as_compute_dtype(*windows, x64=wide))
    x, u, xn, dt = window_transitions(*windows)
    return _Sample(x, u, xn, dt, windows)

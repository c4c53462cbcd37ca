"""Fit the composition term from a few composite transitions (paper 5.2), and store the composite."""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import numpy as np

from .._runtime.precision import as_compute_dtype
from ..coupling import (
    chain_mask,
    coupling_scale,
    estimate_coupling,
    fit_gains,
    fit_state_coupling,
    state_coupling_units,
)
from ..data import sample_transitions, sample_windows, window_transitions
from ..data._range import check_range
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
    warn_idle_inputs,
)
from .ensembles import ensemble_note, member_refs, part_ensembles, parts_calibration, with_models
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
    if horizon < 1:
        raise UsageError(f"horizon must be >= 1, got {horizon}", param="horizon")
    if spec is not None:
        if refs or mask is not None or chain or state_dependent is not None:
            raise UsageError(
                "give spec, or refs (with mask, chain or state_dependent), not both", param=("spec", "refs")
            )
        return _fit_parts(
            Path(spec),
            data,
            transitions=4 if transitions is None else transitions,
            horizon=horizon,
            seed=seed,
            method=method,
            out=out,
            name=name,
            store=store,
            x64=x64,
            report=report,
        )
    refs = _check_request(
        refs, name=name, out=out, mask=mask, chain=chain, method=method, state_dependent=state_dependent
    )
    options = None
    if state_dependent is not None:
        options = TrainOptions(steps=state_dependent.steps, learning_rate=state_dependent.learning_rate, seed=seed)
    st = open_store(store)
    per_member = member_refs(st, refs)
    if per_member is not None:
        if state_dependent is not None or out is not None:
            raise UsageError(
                "with ensembles, fit-coupling fits a constant C per member; leave out state_dependent and out",
                param=("state_dependent", "out"),
            )
        draw = _Draw(4 if transitions is None else transitions, horizon, seed, method)
        return _fit_members(
            st, refs, per_member, data, draw, chain_mask(len(refs)) if chain else _mask(mask), name, x64, report
        )
    with models_precision(x64, st, [st.resolve(r) for r in dict.fromkeys(refs)], report) as wide:
        hashes, models = load_models(st, refs)
        dims = tuple(m.state_dim for m in models)
        block_mask = chain_mask(len(models)) if chain else _mask(mask)
        traj = read_trajectories(data)
        nc, m = sum(dims), sum(model.control_dim for model in models)
        check_data_matches(Composite(models, np.zeros((nc, nc))), traj, data)
        check_range(traj, data, wide)
        warn_idle_inputs(st, hashes, driven_subsystems(traj, tuple(model.control_dim for model in models)), report)
        windows = None
        if state_dependent is not None and transitions is None:
            learn_from, dt = _all_data(traj, m, horizon, wide)
            count = int(learn_from[0].shape[0]) if isinstance(learn_from, tuple) else learn_from.count * horizon
        else:
            xc, uc, xnc, dt, windows = _draw(traj, m, 4 if transitions is None else transitions, horizon, seed, wide)
            learn_from = (xc, uc, xnc) if windows is None else Windows.of(*windows)
            count = int(xc.shape[0])
        provenance = _provenance(traj, count, seed, block_mask, wide, horizon)
        if horizon == 1 and (windows is not None or isinstance(learn_from, Windows)):
            provenance["sampling"] = "recorded times"
        if state_dependent is not None and options is not None:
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
            digest = store_composite(st, hashes, np.zeros((nc, nc)), provenance, name, composite.state_coupling)
            report.note(
                f"fitted a state-dependent C_phi(x) from {count} transitions" + (f"; named {name}" if name else "")
            )
            note_moves(st, report)
            return FitCouplingResult(digest, None, count)
        scale = coupling_scale(models, traj.valid_states())
        C = estimate_coupling(models, xc, uc, xnc, dt, block_mask, method, windows=windows, scale=scale)
        provenance.update(coupling_source="fit", method=method)
        if out is not None:
            save_coupling(out, C)
        digest = store_composite(st, hashes, C, provenance, name)
    with np.printoptions(precision=4, suppress=True, linewidth=120):
        report.note(
            f"fitted C from {count} transitions:\n{C}"
            if nc <= 8
            else f"fitted C ({nc}x{nc}) from {count} transitions; largest entry {np.max(np.abs(C)):.4g}"
        )
    note_moves(st, report)
    return FitCouplingResult(digest, np.asarray(C), count)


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


def _fit_members(st, refs, per_member, data, draw: _Draw, block_mask, name, x64, report: Reporter) -> FitCouplingResult:
    """C per member of an ensemble composite, from the same transitions; an ensemble of composites."""
    with models_precision(x64, st, [st.resolve(r) for r in dict.fromkeys(refs)], report) as wide:
        loaded = [load_models(st, member) for member in per_member]
        models = loaded[0][1]
        nc, m = sum(model.state_dim for model in models), sum(model.control_dim for model in models)
        traj = read_trajectories(data)
        check_data_matches(Composite(models, np.zeros((nc, nc))), traj, data)
        check_range(traj, data, wide)
        warn_idle_inputs(
            st, loaded[0][0], driven_subsystems(traj, tuple(model.control_dim for model in models)), report
        )
        xc, uc, xnc, dt, windows = _draw(traj, m, draw.transitions, draw.horizon, draw.seed, wide)
        scale = coupling_scale(models, traj.valid_states())  # the members' fallbacks (constant coordinates) alike
        Cs = [
            np.asarray(
                estimate_coupling(member, xc, uc, xnc, dt, block_mask, draw.method, windows=windows, scale=scale)
            )
            for _, member in loaded
        ]
        provenance = {
            **_provenance(traj, int(xc.shape[0]), draw.seed, block_mask, wide, draw.horizon),
            "coupling_source": "fit",
            "method": draw.method,
        }
        dims = [model.state_dim for model in models]
        calibration, uncalibrated = parts_calibration(st, list(refs), dims, Cs)
        digest, composites = store_composite_ensemble(
            st,
            per_member,
            Cs,
            provenance,
            name,
            ensemble={"calibration": calibration, "part_ensembles": part_ensembles(st, list(refs))},
        )
    stacked = np.stack(Cs)
    rows, cols = np.nonzero(np.triu(np.any(stacked != 0, axis=0)))
    mean = {f"C[{i},{j}]": float(stacked[:, i, j].mean()) for i, j in zip(rows, cols)}
    spread = {f"C[{i},{j}]": float(stacked[:, i, j].std()) for i, j in zip(rows, cols)}
    _note_spread(report, mean, spread, len(Cs), int(xc.shape[0]))
    ensemble_note(report, len(Cs), calibration, uncalibrated)
    note_moves(st, report)
    return FitCouplingResult(digest, stacked.mean(0), int(xc.shape[0]), mean, composites, spread)


def _note_spread(report: Reporter, mean: dict, spread: dict, members: int, count: int) -> None:
    shown = list(mean.items())[:12]
    for label, value in shown:
        report.note(f"{label} = {value:.6g} +- {spread[label]:.2g} (mean +- std over {members} members)")
    if len(mean) > len(shown):
        report.note(f"... and {len(mean) - len(shown)} more entries")
    report.note(f"fitted C per member from {count} transition(s)")


def _check_request(refs: list[str] | None, *, name, out, mask, chain, method, state_dependent) -> list[str]:
    """The refs of a fit that can be made; refuses one that cannot, before anything is read."""
    if not refs:
        raise UsageError("give refs (the submodels) or spec FILE.toml", param=("refs", "spec"))
    check_new_name(name)
    check_output_path(out, (".npy", ".npz"))
    if mask is not None and chain:
        raise UsageError("give mask or chain, not both", param=("mask", "chain"))
    if method not in ("rk4", "euler"):
        raise UsageError(f"method must be 'rk4' or 'euler', got {method!r}", param="method")
    if state_dependent is not None and out is not None:
        raise UsageError("out writes a constant C; a state-dependent term lives in the store only", param="out")
    return refs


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


def _draw(traj, m: int, count: int, horizon: int, seed: int, wide: bool):
    """(x, u, x', dt, windows) in the compute dtype: ``count`` transitions of uniformly
    sampled data (windows None), else ``count`` windows of ``horizon`` steps, each
    transition with its own dt, and the transitions inside them."""
    if horizon == 1 and traj.uniform and not traj.ragged:
        x, u, xn = sample_transitions(traj.states, traj.controls_or_zeros(m), count, seed)
        return (*as_compute_dtype(x, u, xn, x64=wide), traj.dt, None)
    windows = sample_windows(
        traj.states, traj.controls_or_zeros(m), traj.step_sizes(), traj.lengths, count, horizon, seed
    )
    windows = tuple(as_compute_dtype(*windows, x64=wide))
    return (*window_transitions(*windows), windows)


def _fit_parts(
    spec: Path, data, *, transitions, horizon, seed, method, out, name, store, x64, report: Reporter
) -> FitCouplingResult:
    """Fit a parts file's unknown gains, every other entry of C as the file gives it."""
    check_new_name(name)
    check_output_path(out, (".npy", ".npz"))
    if method not in ("rk4", "euler"):
        raise UsageError(f"method must be 'rk4' or 'euler', got {method!r}", param="method")
    description = read_parts_file(spec, x64=x64)
    wiring = description.wiring
    if not wiring.unknown:
        raise InvalidInputError(f'{spec}: no connection has gain = "fit"; compose it with phctl compose --spec')
    st = open_store(store)
    refs = [e.model for e in description.entries if e.model is not None]
    per_member = member_refs(st, refs) if refs else None
    draw = _Draw(transitions, horizon, seed, method)
    if per_member is not None:
        if out is not None:
            raise UsageError("with ensembles, fit-coupling stores a C per member; leave out out", param="out")
        return _fit_parts_members(st, description, refs, per_member, data, draw, name, x64, report)
    with models_precision(x64, st, [st.resolve(r) for r in dict.fromkeys(refs)], report) as wide:
        hashes, models, objects = load_parts(st, description)
        (xc, uc, xnc, dt, windows), base, unknown, provenance, scale = _gain_problem(
            st, description, hashes, models, data, draw, wide, report
        )
        count = int(xc.shape[0])
        values = fit_gains(models, xc, uc, xnc, dt, base, unknown, method, windows=windows, scale=scale)
        gains = {c.label: float(v) for c, v in zip(wiring.unknown, values)}
        C = wiring.coupling(gains)
        provenance["fitted_gains"] = gains
        if out is not None:
            save_coupling(out, C)
        digest = store_composite(st, hashes, C, provenance, name, objects=objects)
    for label, value in gains.items():
        report.note(f"fitted gain {label} = {value:.6g}")
    report.note(f"fitted {len(gains)} gain(s) from {count} transition(s)" + (f"; named {name}" if name else ""))
    note_moves(st, report)
    return FitCouplingResult(digest, np.asarray(C.to_dense(), np.float64), count, gains)


def _gain_problem(st, description, hashes, models, data, draw: _Draw, wide: bool, report: Reporter):
    """What a parts file's gains are fitted from: the transitions drawn from the composite data
    (checked against the models), C's known part, the unknown entries, the fit's provenance, and
    each coordinate's scale for the residuals (:func:`phctl.coupling.coupling_scale`)."""
    wiring = description.wiring
    traj = read_trajectories(data)
    base = wiring.coupling()
    check_data_matches(Composite(models, base), traj, data)
    check_range(traj, data, wide)
    driven = driven_subsystems(traj, tuple(model.control_dim for model in models))
    warn_idle_inputs(st, learned_hashes(hashes, description), driven, report)
    m = sum(model.control_dim for model in models)
    xc, uc, xnc, dt, windows = _draw(traj, m, draw.transitions, draw.horizon, draw.seed, wide)
    unknown = [(wiring.index(c.a), wiring.index(c.b)) for c in wiring.unknown]
    provenance = {
        **_provenance(traj, int(xc.shape[0]), draw.seed, None, wide, draw.horizon),
        "coupling_source": "fit",
        "method": draw.method,
        "parts": wiring.describe(),
    }
    return (xc, uc, xnc, dt, windows), base, unknown, provenance, coupling_scale(models, traj.valid_states())


def _fit_parts_members(st, description, refs, per_member, data, draw: _Draw, name, x64, report) -> FitCouplingResult:
    """A parts file's unknown gains per member of its ensembles, from the same transitions."""
    wiring = description.wiring
    with models_precision(x64, st, [st.resolve(r) for r in dict.fromkeys(refs)], report) as wide:
        loaded = [load_parts(st, with_models(description, member)) for member in per_member]
        hashes, models, objects = loaded[0]
        (xc, uc, xnc, dt, windows), base, unknown, provenance, scale = _gain_problem(
            st, description, hashes, models, data, draw, wide, report
        )
        fitted = [
            np.asarray(
                fit_gains(member, xc, uc, xnc, dt, base, unknown, draw.method, windows=windows, scale=scale), np.float64
            )
            for _, member, _ in loaded
        ]
        labels = [c.label for c in wiring.unknown]
        per = [dict(zip(labels, (float(v) for v in values))) for values in fitted]
        couplings = [wiring.coupling(g) for g in per]
        mean = {label: float(np.mean([g[label] for g in per])) for label in labels}
        spread = {label: float(np.std([g[label] for g in per])) for label in labels}
        members = [h for h, _, _ in loaded]
        part_refs = [None if e.known else e.model for e in description.entries]
        calibration, uncalibrated = parts_calibration(st, part_refs, [model.state_dim for model in models], couplings)
        digest, composites = store_composite_ensemble(
            st,
            members,
            couplings,
            provenance,
            name,
            ensemble={"calibration": calibration, "part_ensembles": part_ensembles(st, part_refs)},
            own=[{"fitted_gains": g} for g in per],
            objects=objects,
        )
    _note_spread(report, mean, spread, len(per), int(xc.shape[0]))
    ensemble_note(report, len(per), calibration, uncalibrated)
    C = np.mean([np.asarray(c.to_dense(), np.float64) for c in couplings], axis=0)
    note_moves(st, report)
    return FitCouplingResult(digest, C, int(xc.shape[0]), mean, composites, spread)

"""Join stored submodels through a known composition matrix C, and store the composite."""

from __future__ import annotations

import dataclasses
import json
import os
from pathlib import Path

from .._runtime.digest import content_hash
from ..errors import InvalidInputError, UsageError
from ..io.couplings import load_coupling
from ..io.hdf5 import read_trajectories
from ..io.models import load_models, store_composite, store_composite_ensemble
from ..io.store import Store, StorePath, open_store
from ..io.systemfile import is_parts_file, read_parts_file
from ..report import QUIET, Reporter
from ..systems import Composite, check_coupling, coupling_to_json
from .common import (
    CouplingLike,
    check_data_matches,
    check_new_name,
    driven_subsystems,
    learned_hashes,
    load_parts,
    models_precision,
    resolve_system,
    warn_idle_inputs,
)
from .ensembles import Resolution, ensemble_note, member_refs, part_ensembles, parts_calibration, with_models
from .store import note_moves


@dataclasses.dataclass(frozen=True)
class ComposeResult:
    hash: str  # the composite, or the ensemble of composites
    submodels: list[str]  # one hash per subsystem, in the composite's order (of member 0 for an ensemble)
    state_dim: int
    members: list[str] | None = None  # an ensemble's composites, in member order


def compose(
    refs: list[str] | None = None,
    coupling: CouplingLike = None,
    *,
    spec: str | os.PathLike | None = None,
    data: str | os.PathLike | None = None,
    name: str | None = None,
    store: StorePath = None,
    x64: bool = False,
    report: Reporter = QUIET,
) -> ComposeResult:
    """Check C against the submodels and store the composite.

    Arguments:
        refs: the submodels (names, hashes or prefixes), in the order of the composite state.
        coupling: C as an array or SparseCoupling, or the path of a .npy / .npz file.
        spec: a system file (TOML) giving the models and C instead.
        data: composite trajectories, only to check which inputs they drive (a warning
            names submodels that never saw an input but are driven).
        name: name the composite.
        x64: accepted for uniform pipelines; a composite has no dtype of its own (it
            computes in float64 when a submodel is float64).

    Returns:
        A :class:`ComposeResult`.
    """
    if spec is not None and (refs or coupling is not None):
        raise UsageError("give spec, or refs and coupling, not both", param=("spec", "coupling"))
    if spec is not None and is_parts_file(Path(spec)):
        return _compose_parts(Path(spec), data=data, name=name, store=store, x64=x64, report=report)
    refs, coupling = resolve_system(spec, refs, coupling, "model")
    check_new_name(name)
    st = open_store(store)
    if coupling is None:
        error = UsageError if spec is None else InvalidInputError  # the command line's, or the system file's
        raise error(
            f"give coupling C (.npy or .npz) for the submodels{'' if spec is None else f' in {spec}'}", param="coupling"
        )
    C = load_coupling(coupling, x64=x64) if isinstance(coupling, (str, os.PathLike)) else coupling
    resolution = Resolution.of(st, refs)
    with models_precision(x64, st, list(resolution.hashes.values()), report, announce=False):
        per_member = member_refs(st, resolution, refs)
        loaded = [load_models(st, m) for m in (per_member or [refs])]
        for _, models in loaded:
            check_coupling(C, tuple(m.state_dim for m in models))
        hashes, models = loaded[0]
        driven = None
        if data is not None:
            traj = read_trajectories(data)
            check_data_matches(Composite(models, C), traj, data)
            driven = driven_subsystems(traj, tuple(m.control_dim for m in models))
        warn_idle_inputs(st, hashes, driven, report)
        if per_member is None:
            digest = store_composite(st, hashes, C, _given(C), name)
        else:
            dims = [m.state_dim for m in models]
            return _compose_members(st, resolution, per_member, refs, dims, C, _given(C), name, report)
    return _composed(st, digest, hashes, int(C.shape[0]), name, report)


def _compose_members(  # noqa: PLR0913 - the store and the resolved parts, then what the composite records
    st, resolution, per_member, refs, dims, C, provenance, name, report, objects=()
) -> ComposeResult:
    """Store an ensemble of composites, member i from member i of each part's ensemble."""
    calibration, uncalibrated = parts_calibration(resolution, refs, dims, [C])
    digest, composites = store_composite_ensemble(
        st,
        per_member,
        [C] * len(per_member),
        provenance,
        name,
        ensemble={"calibration": calibration, "part_ensembles": part_ensembles(resolution, refs)},
        objects=objects,
    )
    ensemble_note(report, len(per_member), calibration, uncalibrated)
    result = _composed(st, digest, per_member[0], sum(dims), name, report)
    return dataclasses.replace(result, members=composites)


def _given(C) -> dict:
    upper = json.dumps(coupling_to_json(C)["upper"]).encode()
    return {"coupling_source": "given", "coupling_sha256": content_hash(upper)}


def _composed(
    st: Store, digest: str, hashes: list[str], state_dim: int, name: str | None, report: Reporter
) -> ComposeResult:
    note_moves(st, report)
    report.note(
        f"composed {len(hashes)} submodels ({len(set(hashes))} distinct) into a {state_dim}-dimensional model"
        + (f"; named {name}" if name else "")
    )
    return ComposeResult(digest, hashes, state_dim)


def _compose_parts(spec: Path, *, data, name, store, x64, report: Reporter) -> ComposeResult:
    """A composite of named parts: learned ones from their models, known ones from their kinds."""
    description = read_parts_file(spec, x64=x64)
    wiring = description.wiring
    if wiring.unknown:
        raise InvalidInputError(
            f'{spec}: connection {wiring.unknown[0].label} has gain = "fit"; fit it with phctl fit-coupling --spec'
        )
    check_new_name(name)
    st = open_store(store)
    refs = [e.model for e in description.entries if e.model is not None]
    resolution = Resolution.of(st, refs)
    with models_precision(x64, st, list(resolution.hashes.values()), report, announce=False):
        per_member = member_refs(st, resolution, refs) if refs else None
        if per_member is None:
            hashes, models, objects = load_parts(st, description)
        else:  # every member must fit its parts; member 0 stands for them in the checks below
            hashes, models, objects = [load_parts(st, with_models(description, m)) for m in per_member][0]
        C = wiring.coupling()
        composite = Composite(models, C)
        driven = None
        if data is not None:
            traj = read_trajectories(data)
            check_data_matches(composite, traj, data)
            driven = driven_subsystems(traj, tuple(m.control_dim for m in models))
        warn_idle_inputs(st, learned_hashes(hashes, description), driven, report)
        provenance = {**_given(C), "parts": wiring.describe()}
        if per_member is not None:
            part_refs = [None if e.known else e.model for e in description.entries]
            members = []
            for member in per_member:
                learned = iter(member)
                members.append([h if e.known else next(learned) for h, e in zip(hashes, description.entries)])
            dims = [m.state_dim for m in models]
            return _compose_members(st, resolution, members, part_refs, dims, C, provenance, name, report, objects)
        digest = store_composite(st, hashes, C, provenance, name, objects=objects)
    return _composed(st, digest, hashes, wiring.state_dim, name, report)

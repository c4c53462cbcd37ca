"""Join stored submodels through a known composition matrix C, and store the composite."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os
from pathlib import Path

from ..errors import InvalidInputError
from ..io.couplings import load_coupling
from ..io.hdf5 import read_trajectories
from ..io.models import load_models, store_composite
from ..io.store import StorePath, open_store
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


@dataclasses.dataclass(frozen=True)
class ComposeResult:
    hash: str
    submodels: list[str]  # one hash per subsystem, in the composite's order
    state_dim: int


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
        raise InvalidInputError("give spec, or refs and coupling, not both", param=("spec", "coupling"))
    if spec is not None and is_parts_file(Path(spec)):
        return _compose_parts(Path(spec), data=data, name=name, store=store, x64=x64, report=report)
    refs, coupling = resolve_system(spec, refs, coupling, "model")
    check_new_name(name)
    st = open_store(store)
    if coupling is None:
        raise InvalidInputError("give coupling C (.npy or .npz) for the submodels", param="coupling")
    C = load_coupling(coupling) if isinstance(coupling, (str, os.PathLike)) else coupling
    with models_precision(x64, st, [st.resolve(r) for r in dict.fromkeys(refs)], report, announce=False):
        hashes, models = load_models(st, refs)
        check_coupling(C, tuple(m.state_dim for m in models))
        driven = None
        if data is not None:
            traj = read_trajectories(data)
            check_data_matches(Composite(models, C), traj, data)
            driven = driven_subsystems(traj, tuple(m.control_dim for m in models))
        warn_idle_inputs(st, hashes, driven, report)
        digest = store_composite(st, hashes, C, _given(C), name)
    return _composed(digest, hashes, int(C.shape[0]), name, report)


def _given(C) -> dict:
    upper = json.dumps(coupling_to_json(C)["upper"]).encode()
    return {"coupling_source": "given", "coupling_sha256": hashlib.sha256(upper).hexdigest()}


def _composed(digest: str, hashes: list[str], state_dim: int, name: str | None, report: Reporter) -> ComposeResult:
    report.note(
        f"composed {len(hashes)} submodels ({len(set(hashes))} distinct) into a {state_dim}-dimensional model"
        + (f"; named {name}" if name else "")
    )
    return ComposeResult(digest, hashes, state_dim)


def _compose_parts(spec: Path, *, data, name, store, x64, report: Reporter) -> ComposeResult:
    """A composite of named parts: learned ones from their models, known ones from their kinds."""
    description = read_parts_file(spec)
    wiring = description.wiring
    if wiring.unknown:
        raise InvalidInputError(
            f'{spec}: connection {wiring.unknown[0].label} has gain = "fit"; fit it with phctl fit-coupling --spec'
        )
    check_new_name(name)
    st = open_store(store)
    refs = [e.model for e in description.entries if e.model is not None]
    with models_precision(x64, st, [st.resolve(r) for r in dict.fromkeys(refs)], report, announce=False):
        hashes, models, objects = load_parts(st, description)
        C = wiring.coupling()
        composite = Composite(models, C)
        driven = None
        if data is not None:
            traj = read_trajectories(data)
            check_data_matches(composite, traj, data)
            driven = driven_subsystems(traj, tuple(m.control_dim for m in models))
        warn_idle_inputs(st, learned_hashes(hashes, description), driven, report)
        provenance = {**_given(C), "parts": wiring.describe()}
        digest = store_composite(st, hashes, C, provenance, name, objects=objects)
    return _composed(digest, hashes, wiring.state_dim, name, report)

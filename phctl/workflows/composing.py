"""Join stored submodels through a known composition matrix C, and store the composite."""

from __future__ import annotations

import dataclasses
import hashlib
import json
import os

from ..errors import InvalidInputError
from ..io.couplings import load_coupling
from ..io.hdf5 import read_trajectories
from ..io.models import load_models, store_composite
from ..io.store import StorePath, open_store
from ..report import QUIET, Reporter
from ..systems import Composite, check_coupling, coupling_to_json
from .common import (
    CouplingLike,
    check_data_matches,
    check_new_name,
    driven_subsystems,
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
        upper = json.dumps(coupling_to_json(C)["upper"]).encode()
        provenance = {"coupling_source": "given", "coupling_sha256": hashlib.sha256(upper).hexdigest()}
        digest = store_composite(st, hashes, C, provenance, name)
    state_dim = int(C.shape[0])
    report.note(
        f"composed {len(hashes)} submodels ({len(set(hashes))} distinct) into a {state_dim}-dimensional model"
        + (f"; named {name}" if name else "")
    )
    return ComposeResult(digest, hashes, state_dim)

"""phctl compose: join stored submodels through a known composition matrix C."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from .common import NameOption, StoreOption, check_name_early, emit, note, warn


def compose(
    refs: Annotated[list[str] | None, typer.Argument(help="Submodels, in the order of the composite state.")] = None,
    coupling: Annotated[
        Path | None,
        typer.Option(
            "--coupling", help="Composition matrix C: dense .npy or sparse .npz; skew-symmetric, zero diagonal blocks."
        ),
    ] = None,
    spec: Annotated[
        Path | None, typer.Option("--spec", help="A system file (TOML) listing models with counts and the coupling.")
    ] = None,
    data: Annotated[
        Path | None, typer.Option("--data", help="Composite data to check which inputs are driven.")
    ] = None,
    name: NameOption = None,
    store: StoreOption = None,
    x64: Annotated[
        bool,
        typer.Option(
            "--x64",
            help="Accepted for uniform pipelines: a composite has no dtype of its "
            "own (it computes in float64 when a submodel is float64, or under --x64).",
        ),
    ] = False,
) -> None:
    """Compose submodels with a known C; the last stdout line is the composite's hash."""
    from .common import resolve_spec

    refs, coupling = resolve_spec(spec, refs, coupling, "model")
    emit(run_compose(refs, coupling, data=data, name=name, store=store, x64=x64))


def run_compose(refs, coupling, *, data=None, name=None, store=None, x64=False) -> str:
    """Check C against the submodels, store the composite; returns its hash.

    Float32 and float64 submodels mix: the composite stores references, and
    computes in float64 whenever one of them is float64.
    """
    check_name_early(name)
    from .common import compute_precision, load_coupling, open_store

    st = open_store(store)
    C = load_coupling(coupling) if isinstance(coupling, Path) else coupling
    with compute_precision(x64, st, [st.resolve(r) for r in dict.fromkeys(refs)], announce=False):
        return _compose(st, refs, C, data, name)


def _compose(st, refs, C, data, name) -> str:
    from ..systems import check_coupling
    from .common import check_data_matches, driven_subsystems, input_warning, resolve_models, store_composite

    hashes, models = resolve_models(st, refs)
    check_coupling(C, tuple(m.state_dim for m in models))
    driven = None
    if data is not None:
        from ..io.hdf5 import read_trajectories
        from ..systems import Composite

        traj = read_trajectories(data)
        check_data_matches(Composite(models, C), traj, data)
        driven = driven_subsystems(traj, tuple(m.control_dim for m in models))
    message = input_warning(st, hashes, driven)
    if message:
        warn(message)
    import hashlib
    import json

    from ..systems import coupling_to_json

    upper = json.dumps(coupling_to_json(C)["upper"]).encode()
    provenance = {"coupling_source": "given", "coupling_sha256": hashlib.sha256(upper).hexdigest()}
    digest = store_composite(st, hashes, C, provenance, name)
    note(
        f"composed {len(hashes)} submodels ({len(set(hashes))} distinct) into a {C.shape[0]}-dimensional model"
        + (f"; named {name}" if name else "")
    )
    return digest

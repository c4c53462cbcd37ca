"""phctl fit-coupling: learn a constant C from a few composite transitions."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated, Optional

import typer

from .common import NameOption, StoreOption, check_name_early, check_output_path, emit, note, warn


def fit_coupling(
    refs: Annotated[list[str], typer.Argument(help="Submodels, in the order of the composite state.")],
    data: Annotated[Path, typer.Option("--data", help="Composite trajectories to draw transitions from.")],
    transitions: Annotated[int, typer.Option(help="Transitions drawn uniformly from all trajectories.")] = 4,
    seed: Annotated[int, typer.Option(help="Seed of the draw.")] = 0,
    out: Annotated[Optional[Path], typer.Option("--out", help="Write the learned C here (.npy).")] = None,
    mask: Annotated[Optional[Path], typer.Option(help="k x k 0/1 matrix (.npy): which subsystem pairs may couple.")] = None,
    chain: Annotated[bool, typer.Option("--chain", help="Only neighbours i, i+1 may couple.")] = False,
    method: Annotated[str, typer.Option(help="rk4: least squares refined by Gauss-Newton on the RK4 step; "
                                        "euler: the paper's least squares alone.")] = "rk4",
    name: NameOption = None,
    store: StoreOption = None,
) -> None:
    """Least-squares fit of C (paper 5.2); stores the composite, last stdout line its hash."""
    digest, _ = run_fit_coupling(refs, data, transitions=transitions, seed=seed, out=out, mask=mask, chain=chain,
                                 method=method, name=name, store=store)
    emit(digest)


def run_fit_coupling(refs, data, *, transitions=4, seed=0, out=None, mask=None, chain=False, method="rk4",
                     name=None, store=None):
    """Fit C, store the composite (and write --out); returns (hash, C)."""
    check_name_early(name)
    check_output_path(out, (".npy",))
    from ..errors import InvalidInputError

    if mask is not None and chain:
        raise InvalidInputError("give --mask or --chain, not both")
    if method not in ("rk4", "euler"):
        raise InvalidInputError(f"--method must be 'rk4' or 'euler', got {method!r}")
    import numpy as np

    from ..coupling import chain_mask, fit_coupling, sample_transitions
    from ..io.hdf5 import read_trajectories
    from ..systems import Composite
    from .common import (as_float32, check_data_matches, driven_subsystems, input_warning, load_matrix,
                         open_store, resolve_models, store_composite)

    st = open_store(store)
    hashes, models = resolve_models(st, refs)
    dims = tuple(m.state_dim for m in models)
    block_mask = None
    if chain:
        block_mask = chain_mask(len(models))
    elif mask is not None:
        block_mask = load_matrix(mask, "mask") != 0
    traj = read_trajectories(data)
    nc = sum(dims)
    check_data_matches(Composite(models, np.zeros((nc, nc))), traj, data)
    message = input_warning(st, hashes, driven_subsystems(traj, tuple(m.control_dim for m in models)))
    if message:
        warn(message)
    x, u, xn = sample_transitions(traj.states, traj.controls_or_zeros(sum(m.control_dim for m in models)),
                                  transitions, seed)
    x32, u32, xn32 = as_float32(x, u, xn)
    C = fit_coupling(models, x32, u32, xn32, traj.dt, block_mask, method)
    provenance = {
        "coupling_source": "fit",
        "method": method,
        "data_sha256": traj.content_hash(),
        "transitions": transitions,
        "seed": seed,
        "mask": None if block_mask is None else np.asarray(block_mask, int).tolist(),
    }
    if out is not None:
        from ..io.atomic import atomic_path

        with atomic_path(out) as tmp:
            with open(tmp, "wb") as f:
                np.save(f, C)
    digest = store_composite(st, hashes, C, provenance, name)
    with np.printoptions(precision=4, suppress=True, linewidth=120):
        note(f"fitted C from {transitions} transitions:\n{C}" if nc <= 8 else
             f"fitted C ({nc}x{nc}) from {transitions} transitions; largest entry {np.max(np.abs(C)):.4g}")
    return digest, C

"""phctl fit-coupling: learn the composition term from a few composite transitions."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from .common import NameOption, StoreOption, X64Option, check_name_early, check_output_path, emit, note, warn


def fit_coupling(
    refs: Annotated[list[str], typer.Argument(help="Submodels, in the order of the composite state.")],
    data: Annotated[Path, typer.Option("--data", help="Composite trajectories to draw transitions from.")],
    transitions: Annotated[
        int | None,
        typer.Option(
            help="Transitions drawn uniformly from all trajectories [default: 4; all with --state-dependent]."
        ),
    ] = None,
    seed: Annotated[int, typer.Option(help="Seed of the draw (and of the network with --state-dependent).")] = 0,
    out: Annotated[
        Path | None, typer.Option("--out", help="Write the learned constant C here (.npy or sparse .npz).")
    ] = None,
    mask: Annotated[
        Path | None, typer.Option(help="k x k 0/1 matrix (.npy): which subsystem pairs may couple.")
    ] = None,
    chain: Annotated[bool, typer.Option("--chain", help="Only neighbours i, i+1 may couple.")] = False,
    method: Annotated[
        str,
        typer.Option(
            help="rk4: least squares refined by Gauss-Newton on the RK4 step; euler: the paper's least squares alone."
        ),
    ] = "rk4",
    state_dependent: Annotated[
        bool,
        typer.Option(
            "--state-dependent",
            help="Learn C_phi(x), an MLP of the composite state, by gradient descent with the submodels frozen.",
        ),
    ] = False,
    steps: Annotated[int, typer.Option(help="Adam steps for --state-dependent.")] = 5000,
    lr: Annotated[float, typer.Option("--lr", help="Peak learning rate for --state-dependent (cosine decay).")] = 1e-3,
    width: Annotated[int, typer.Option(help="Hidden units of C_phi's MLP.")] = 32,
    depth: Annotated[int, typer.Option(help="Hidden layers of C_phi's MLP.")] = 2,
    name: NameOption = None,
    store: StoreOption = None,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress bar.")] = False,
    x64: X64Option = False,
) -> None:
    """Fit the composition term (paper 5.2); stores the composite, last stdout line its hash."""
    digest, _ = run_fit_coupling(
        refs,
        data,
        transitions=transitions,
        seed=seed,
        out=out,
        mask=mask,
        chain=chain,
        method=method,
        state_dependent=state_dependent,
        steps=steps,
        lr=lr,
        width=width,
        depth=depth,
        name=name,
        store=store,
        quiet=quiet,
        x64=x64,
    )
    emit(digest)


def run_fit_coupling(
    refs,
    data,
    *,
    transitions=None,
    seed=0,
    out=None,
    mask=None,
    chain=False,
    method="rk4",
    state_dependent=False,
    steps=5000,
    lr=1e-3,
    width=32,
    depth=2,
    name=None,
    store=None,
    quiet=True,
    x64=False,
):
    """Fit C (or C_phi), store the composite (and write --out); returns (hash, C or None)."""
    check_name_early(name)
    check_output_path(out, (".npy", ".npz"))
    from ..errors import InvalidInputError

    if mask is not None and chain:
        raise InvalidInputError("give --mask or --chain, not both")
    if method not in ("rk4", "euler"):
        raise InvalidInputError(f"--method must be 'rk4' or 'euler', got {method!r}")
    if state_dependent and out is not None:
        raise InvalidInputError("--out writes a constant C; a state-dependent term lives in the store only")
    from ..training import TrainOptions
    from .common import compute_precision, open_store

    options = TrainOptions(steps=steps, learning_rate=lr, seed=seed) if state_dependent else None
    st = open_store(store)
    with compute_precision(x64, st, [st.resolve(r) for r in dict.fromkeys(refs)]) as wide:
        return _fit(
            st,
            refs,
            data,
            transitions,
            seed,
            out,
            mask,
            chain,
            method,
            state_dependent,
            options,
            width,
            depth,
            name,
            quiet,
            wide,
        )


def _fit(
    st,
    refs,
    data,
    transitions,
    seed,
    out,
    mask,
    chain,
    method,
    state_dependent,
    options,
    width,
    depth,
    name,
    quiet,
    x64,
):
    import numpy as np

    from ..coupling import chain_mask, fit_coupling, fit_state_coupling, sample_transitions
    from ..io.hdf5 import read_trajectories
    from ..systems import Composite
    from .common import (
        as_compute_dtype,
        check_data_matches,
        driven_subsystems,
        input_warning,
        load_matrix,
        resolve_models,
        save_coupling,
        store_composite,
    )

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
    controls = traj.controls_or_zeros(sum(m.control_dim for m in models))
    if state_dependent and transitions is None:
        x, u, xn = traj.transitions(sum(m.control_dim for m in models))
    else:
        x, u, xn = sample_transitions(traj.states, controls, 4 if transitions is None else transitions, seed)
    xc, uc, xnc = as_compute_dtype(x, u, xn, x64=x64)
    provenance = {
        "data_sha256": traj.content_hash(),
        "transitions": int(x.shape[0]),
        "seed": seed,
        "mask": None if block_mask is None else np.asarray(block_mask, int).tolist(),
        **({"dtype": "float64"} if x64 else {}),  # the precision of the fit (float32 fits keep their hashes)
    }
    if state_dependent:
        from .train import _progress

        with _progress(options.steps, quiet) as on_block:
            composite = fit_state_coupling(
                models, xc, uc, xnc, traj.dt, block_mask, options=options, width=width, depth=depth, on_block=on_block
            )
        provenance.update(coupling_source="fit", method="state-dependent", training=options.to_json())
        digest = store_composite(st, hashes, np.zeros((nc, nc)), provenance, name, composite.state_coupling)
        note(f"fitted a state-dependent C_phi(x) from {x.shape[0]} transitions" + (f"; named {name}" if name else ""))
        return digest, None
    C = fit_coupling(models, xc, uc, xnc, traj.dt, block_mask, method)
    provenance.update(coupling_source="fit", method=method)
    if out is not None:
        save_coupling(out, C)
    digest = store_composite(st, hashes, C, provenance, name)
    with np.printoptions(precision=4, suppress=True, linewidth=120):
        note(
            f"fitted C from {x.shape[0]} transitions:\n{C}"
            if nc <= 8
            else f"fitted C ({nc}x{nc}) from {x.shape[0]} transitions; largest entry {np.max(np.abs(C)):.4g}"
        )
    return digest, C

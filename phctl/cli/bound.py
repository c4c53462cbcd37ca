"""phctl bound: Theorem 1's error bound for a composite model, against its measured error."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from .console import emit, stdout_console
from .options import StoreOption


def bound(
    ref: Annotated[str, typer.Argument(help="A composite model: name, hash or hash prefix.")],
    data: Annotated[
        Path,
        typer.Option(
            "--data", help="Composite trajectories written by 'phctl simulate' (they record the true system)."
        ),
    ],
    json_output: Annotated[bool, typer.Option("--json", help="One JSON object on stdout instead of tables.")] = False,
    max_points: Annotated[int, typer.Option(help="Use at most this many states (a uniform sample).")] = 20_000,
    seed: Annotated[int, typer.Option(help="Seed of the sample of states.")] = 0,
    norm: Annotated[
        str,
        typer.Option(
            help="scaled: each coordinate over its spread in the data (the same figures in any units); "
            "euclidean: the state's own units, as the paper."
        ),
    ] = "scaled",
    store: StoreOption = None,
) -> None:
    """Theorem 1 on the data's states: per-subsystem errors, the bound, the measured error.

    Over the states of the data, per subsystem i and pair i != j:
    eps_i = max ||P_i - P_i,theta||, eta_i = max ||grad H_i - grad H_i,theta||,
    gamma_ij = max ||(C_ij - Cphi_ij) grad H_j||, sigma_ij = max ||Cphi_ij||_2.

    bound = sum_i eps_i + sum_{i!=j} (gamma_ij + sigma_ij eta_j) is never below
    the measured max ||P_c - P_c,theta||; the paper's printed form is shown too.
    With --norm scaled (the default) every norm is taken in the coordinates x / s,
    s each coordinate's standard deviation in the data, so the figures do not depend
    on the units; --norm euclidean takes them in the data's own units.
    """
    import json

    from .. import workflows
    from ..io.hdf5 import prefetch_trajectories

    prefetch_trajectories(data)  # read while JAX imports
    found = workflows.bound(ref, data, max_points=max_points, seed=seed, norm=norm, store=store)
    digest, result = found.hash, found.values
    if json_output:
        emit(json.dumps({"model": digest, "data": str(data), **result}))
        return
    from rich.table import Table

    k = result["num_subsystems"]
    eps, eta, gamma, sigma = result["eps"], result["eta"], result["gamma"], result["sigma"]
    per = Table(title=f"Theorem 1 for composite {digest[:12]} on {data} ({result['num_states']} states, {norm} norms)")
    per.caption = (
        "eps_i: max ||P_i - P_i,theta||; eta_i: max ||grad H_i - grad H_i,theta||; "
        "gamma_ij: max ||(C_ij - Cphi_ij) grad H_j||; sigma_ij: ||Cphi_ij||_2; sums over j != i"
    )
    for c in ("subsystem", "eps_i", "eta_i", "sum_j gamma_ij", "sum_j sigma_ij eta_j"):
        per.add_column(c, justify="right", no_wrap=True)
    for i in range(k):
        others = [j for j in range(k) if j != i]
        per.add_row(
            str(i + 1),
            f"{eps[i]:.3e}",
            f"{eta[i]:.3e}",
            f"{sum(gamma[i][j] for j in others):.3e}",
            f"{sum(sigma[i][j] * eta[j] for j in others):.3e}",
        )
    out = stdout_console()
    out.print(per)
    summary = Table(title="composite vector field error ||P_c - P_c,theta||")
    summary.add_column("quantity")
    summary.add_column("value", justify="right")
    summary.add_row("measured error (max over the states)", f"{result['measured_error']:.3e}")
    summary.add_row("bound: sum eps + sum_{i!=j} (gamma + sigma eta)", f"{result['bound']:.3e}")
    summary.add_row("  paper's printed form (not a bound in general)", f"{result['bound_paper_form']:.3e}")
    summary.add_row("  max over the states of the bound at each state", f"{result['pointwise_bound_max']:.3e}")
    summary.add_row("measured error / bound", f"{result['measured_error'] / max(result['bound'], 1e-300):.1%}")
    out.print(summary)

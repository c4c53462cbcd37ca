"""phctl bound: Theorem 1's error bound for a composite model, against its measured error."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from .common import StoreOption, emit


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
    store: StoreOption = None,
) -> None:
    """Theorem 1 on the data's states: per-subsystem errors, the bound, the measured error.

    Over the states of the data, per subsystem i and pair i != j:
    eps_i = max ||P_i - P_i,theta||, eta_i = max ||grad H_i - grad H_i,theta||,
    gamma_ij = max ||(C_ij - Cphi_ij) grad H_j||, sigma_ij = max ||Cphi_ij||_2.

    bound = sum_i eps_i + sum_{i!=j} (gamma_ij + sigma_ij eta_j) is never below
    the measured max ||P_c - P_c,theta||; the paper's printed form is shown too.
    """
    import json

    digest, result = run_bound(ref, data, max_points=max_points, seed=seed, store=store)
    if json_output:
        emit(json.dumps({"model": digest, "data": str(data), **result}))
        return
    from rich.table import Table

    from .common import stdout_console

    k = result["num_subsystems"]
    eps, eta, gamma, sigma = result["eps"], result["eta"], result["gamma"], result["sigma"]
    per = Table(title=f"Theorem 1 for composite {digest[:12]} on {data} ({result['num_states']} states)")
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


def run_bound(ref, data, *, max_points=20_000, seed=0, store=None):
    """Load the composite and the data's true system, evaluate the bound; returns (hash, result dict)."""
    from ..errors import InvalidInputError
    from .common import compute_precision, open_store

    if max_points < 1:
        raise InvalidInputError(f"--max-points must be >= 1, got {max_points}")
    st = open_store(store)
    digest = st.resolve(ref)
    with compute_precision(False, st, [digest], announce=False):  # float64 models load in float64
        return _bound(st, digest, ref, data, max_points, seed)


def _bound(st, digest, ref, data, max_points, seed):
    from ..bound import composite_error_bound, sample_states
    from ..errors import InvalidInputError
    from ..io.hdf5 import read_trajectories
    from ..systems import Composite, system_from_description
    from .common import check_data_matches, resolve_models

    (digest,), (model,) = resolve_models(st, [digest])
    if not isinstance(model, Composite):
        raise InvalidInputError(
            f"{ref} is a submodel, not a composite; Theorem 1 bounds a composition (see 'phctl compose')"
        )
    traj = read_trajectories(data)
    desc = traj.meta.get("system")
    if not isinstance(desc, dict):
        raise InvalidInputError(
            f"{data}: no true system recorded (attribute 'system'); the bound needs data written by 'phctl simulate'"
        )
    if desc.get("kind") == "phctl-model":
        raise InvalidInputError(f"{data}: holds a model's predictions, not simulated data of a true system")
    if desc.get("kind") != "composite":
        raise InvalidInputError(
            f"{data}: records a single {desc.get('kind')} system, not a composite; Theorem 1 needs composite data"
        )
    try:
        true = system_from_description(desc)
    except (KeyError, TypeError, ValueError) as e:
        raise InvalidInputError(f"{data}: the recorded system description is malformed ({e})") from None
    check_data_matches(model, traj, data)
    if traj.state_dim != true.state_dim:
        raise InvalidInputError(
            f"{data}: states have dimension {traj.state_dim} but the recorded system's is {true.state_dim}"
        )
    x, u = sample_states(traj.states, traj.controls_or_zeros(true.control_dim), max_points, seed)
    return digest, composite_error_bound(true, model, x, u)

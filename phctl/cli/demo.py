"""phctl demo: the paper's whole experiment on the bundled sample data."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from .common import StoreOption, note

# The files `sample_data/make.sh` writes with `phctl simulate`.
FILES = {
    "smd1_train": "smd1_train.h5",
    "smd1_test": "smd1_test.h5",
    "smd2_train": "smd2_train.h5",
    "smd2_test": "smd2_test.h5",
    "composite_train": "composite_train.h5",
    "composite_test": "composite_test.h5",
    "coupling": "coupling.npy",
}


def _find_sample_data(explicit: Path | None) -> Path:
    from ..errors import InvalidInputError

    candidates = [explicit] if explicit else [Path("sample_data"), Path(__file__).resolve().parents[2] / "sample_data"]
    for c in candidates:
        if c is not None and all((c / f).is_file() for f in FILES.values()):
            return c
    where = explicit or "./sample_data"
    raise InvalidInputError(
        f"sample data not found in {where}; run from the phctl checkout or pass --data-dir "
        "(sample_data/make.sh regenerates it)"
    )


def demo(
    data_dir: Annotated[
        Path | None, typer.Option(help="Directory with the sample files [default: ./sample_data].")
    ] = None,
    steps: Annotated[int, typer.Option(help="Training steps per submodel (the paper's: 20000).")] = 20_000,
    transitions: Annotated[int, typer.Option(help="Composite transitions to fit C from.")] = 4,
    seed: Annotated[int, typer.Option(help="Seed of training and of the transitions drawn.")] = 0,
    store: StoreOption = None,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress bars.")] = False,
) -> None:
    """Train both submodels, compose with the known C, fit C from 4 transitions, roll out."""
    import numpy as np

    from .compose import run_compose
    from .fit_coupling import run_fit_coupling
    from .rollout import run_rollout
    from .train import run_train

    d = _find_sample_data(data_dir)
    from ..parallel import request_one_thread_for_small_steps

    request_one_thread_for_small_steps(32)  # as phctl train does for batch 32 (the same bits, sooner)
    f = {k: d / v for k, v in FILES.items()}
    rows = []
    subs = []
    for i in (1, 2):
        note(f"[bold]submodel {i}[/bold]: training on {f[f'smd{i}_train']}")
        digest, _ = run_train(
            f[f"smd{i}_train"],
            test=f[f"smd{i}_test"],
            steps=steps,
            seed=seed,
            name=f"demo-smd{i}",
            store=store,
            quiet=quiet,
        )
        subs.append(digest)
        _, _, m = run_rollout(digest, f[f"smd{i}_test"], store=store)
        rows.append((f"submodel {i}", f[f"smd{i}_test"].name, m))
    note("[bold]composite[/bold] with the known C")
    known = run_compose(subs, f["coupling"], data=f["composite_test"], name="demo-known-C", store=store)
    _, _, m = run_rollout(known, f["composite_test"], store=store)
    rows.append(("composite, known C", f["composite_test"].name, m))
    note(f"[bold]composite[/bold] with C fitted from {transitions} transitions of {f['composite_train'].name}")
    fitted, C = run_fit_coupling(
        subs, f["composite_train"], transitions=transitions, seed=seed, name="demo-fitted-C", store=store
    )
    _, _, m = run_rollout(fitted, f["composite_test"], store=store)
    rows.append(("composite, fitted C", f["composite_test"].name, m))
    C_true = np.load(f["coupling"])
    from rich.table import Table

    from .common import stdout_console

    t = Table(title="phctl demo: the paper's experiment (Neary & Topcu 2023) on sample_data/")
    for c in ("model", "one-step", "vs identity", "rollout", "max dH/dt-y.u"):
        t.add_column(c, justify="right" if c != "model" else "left", no_wrap=True)
    for label, _data_name, m in rows:
        t.add_row(
            label,
            f"{m['one_step_error']:.3g}",
            f"{m['one_step_error'] / m['identity_one_step_error']:.2%}",
            f"{m['rollout_error']:.3g}",
            f"{m['max_power_violation']:.2g}",
        )
    out = stdout_console()
    out.print(t)
    out.print(
        "test data: smd1_test.h5, smd2_test.h5, composite_test.h5 (20 trajectories of 500 steps each)\n"
        "one-step / rollout: mean Euclidean error of one RK4 step / of the whole predicted trajectory; "
        "vs identity: one-step error relative to predicting x[t+1] = x[t]; "
        "max dH/dt-y.u <= 0 (up to float32 rounding, ~1e-9): the model is passive",
        markup=False,
    )
    out.print(f"fitted C: largest entry-wise error against the true C {np.max(np.abs(C - C_true)):.2e}")
    out.print("models are named demo-smd1, demo-smd2, demo-known-C, demo-fitted-C (see 'phctl store ls')")

"""The paper's whole experiment on the bundled sample data, through the other workflows."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from .._runtime.parallel import request_one_thread_for_small_steps
from ..errors import InvalidInputError, UsageError
from ..io.couplings import load_matrix
from ..io.store import StorePath
from ..report import QUIET, Reporter
from ..training import TrainOptions
from .composing import compose
from .coupling import fit_coupling
from .rollouts import rollout
from .training import train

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


@dataclasses.dataclass(frozen=True)
class DemoResult:
    rows: list[tuple[str, str, dict]]  # (model, test file, rollout metrics)
    coupling_error: float  # largest entry-wise |C_fit - C_true|


def find_sample_data(explicit: str | Path | None) -> Path:
    """The sample data directory: ``explicit``, else ./sample_data, else the checkout's."""
    here = Path(__file__).resolve().parents[2] / "sample_data"
    candidates = [Path(explicit)] if explicit else [Path("sample_data"), here]
    for c in candidates:
        if all((c / f).is_file() for f in FILES.values()):
            return c
    where = explicit or "./sample_data"
    raise InvalidInputError(
        f"sample data not found in {where}; run from the phctl checkout or pass --data-dir "
        "(sample_data/make.sh regenerates it)"
    )


def demo(
    data_dir: str | Path | None = None,
    *,
    steps: int = 20_000,
    transitions: int = 4,
    seed: int = 0,
    store: StorePath = None,
    report: Reporter = QUIET,
) -> DemoResult:
    """Train both submodels, compose with the known C, fit C from ``transitions`` transitions, roll out.

    The models are named demo-smd1, demo-smd2, demo-known-C and demo-fitted-C.
    """
    options = TrainOptions(steps=steps, seed=seed)  # the options are checked before any work
    if transitions < 1:
        raise UsageError(f"transitions must be >= 1, got {transitions}", param="transitions")
    d = find_sample_data(data_dir)
    request_one_thread_for_small_steps(32)  # as phctl train does for batch 32 (the same bits, sooner)
    f = {k: d / v for k, v in FILES.items()}
    rows = []
    subs = []
    for i in (1, 2):
        report.note(f"submodel {i}: training on {f[f'smd{i}_train']}")
        trained = train(
            f[f"smd{i}_train"],
            test=f[f"smd{i}_test"],
            options=options,
            name=f"demo-smd{i}",
            store=store,
            report=report,
        )
        digest = trained.models[0].hash
        subs.append(digest)
        rows.append(
            (
                f"submodel {i}",
                f[f"smd{i}_test"].name,
                rollout(digest, f[f"smd{i}_test"], store=store, report=report).metrics,
            )
        )
    report.note("composite with the known C")
    known = compose(subs, f["coupling"], data=f["composite_test"], name="demo-known-C", store=store, report=report)
    rows.append(
        (
            "composite, known C",
            f["composite_test"].name,
            rollout(known.hash, f["composite_test"], store=store, report=report).metrics,
        )
    )
    report.note(f"composite with C fitted from {transitions} transitions of {f['composite_train'].name}")
    fitted = fit_coupling(
        subs, f["composite_train"], transitions=transitions, seed=seed, name="demo-fitted-C", store=store, report=report
    )
    rows.append(
        (
            "composite, fitted C",
            f["composite_test"].name,
            rollout(fitted.hash, f["composite_test"], store=store, report=report).metrics,
        )
    )
    C_true = load_matrix(f["coupling"])
    return DemoResult(rows, float(np.max(np.abs(np.asarray(fitted.C) - C_true))))

"""C fitted from a few composite transitions in mixed units: weighted residuals against unweighted.

    python benchmarks/coupling_units.py [--draws 10] [--transitions 4] [--steps 20000] [--units standardise]

The paper's pair (sample_data/) twice: as written, and with every coordinate multiplied by
its own factor, as a recording in mixed units would give it (subsystem 1's q by 100,
subsystem 2's p by 100; each part's f_q f_p is then 100, one energy unit for both, so the
true C in the new units is S C S / 100). Both parts are trained with phctl's defaults on
their own data in each unit system, standardised in both (``workflows.train`` with
``units="standardise"``, which ``--units auto`` picks for the scaled data only), so that the
two unit systems train the same models up to float32 rounding. C is fitted from ``--transitions`` transitions of the composite data, drawn
``--draws`` times, by phctl's fit (each coordinate's residual over its spread in the data,
:func:`phctl.coupling.coupling_scale`) and by the same fit unweighted (``scale`` = 1, the
fit of before). Prints the median and quartiles over the draws of ||C_fit - C_true|| /
||C_true|| (Frobenius), C_fit taken back to the data's original units.
"""

from __future__ import annotations

import argparse
import os
import tempfile

import h5py
import numpy as np

from phctl import workflows
from phctl.coupling import coupling_scale, estimate_coupling
from phctl.data import sample_transitions
from phctl.io.hdf5 import read_trajectories
from phctl.io.models import load_models
from phctl.io.store import open_store
from phctl.training import TrainOptions

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
S = os.path.join(ROOT, "sample_data")
FACTORS = np.array([100.0, 1.0, 1.0, 100.0])  # (q1, p1, q2, p2)
ENERGY = 100.0  # f_q f_p of each part


def scaled_copy(src: str, dst: str, factors: np.ndarray) -> None:
    """``src`` with its states times ``factors`` (the rest, and the attributes, as they are)."""
    with h5py.File(src) as f, h5py.File(dst, "w") as g:
        for key in f:
            g[key] = f[key][()] * factors if key in ("states", "states_clean") else f[key][()]
        for key, value in f.attrs.items():
            g.attrs[key] = value


def fitted_errors(models, composite, C_true, back, draws: int, transitions: int) -> dict[str, np.ndarray]:
    scale = coupling_scale(models, composite.valid_states())
    out: dict[str, list[float]] = {"weighted": [], "unweighted": []}
    for seed in range(draws):
        x, u, xn = sample_transitions(composite.states, composite.controls_or_zeros(2), transitions, seed)
        for label, s in (("weighted", scale), ("unweighted", np.ones(4))):
            C = back(estimate_coupling(models, x, u, xn, composite.dt, scale=s))
            out[label].append(float(np.linalg.norm(C - C_true) / np.linalg.norm(C_true)))
    return {k: np.percentile(v, [25, 50, 75]) for k, v in out.items()}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--draws", type=int, default=10)
    ap.add_argument("--transitions", type=int, default=4)
    ap.add_argument("--steps", type=int, default=20_000)
    ap.add_argument("--units", default="standardise", help="how both unit systems train (train --units)")
    args = ap.parse_args()
    C_true = np.load(os.path.join(S, "coupling.npy"))
    with tempfile.TemporaryDirectory() as tmp:
        store = os.path.join(tmp, "store")
        settings = {
            "as written": (np.ones(4), lambda C: C),
            "mixed units": (FACTORS, lambda C: C * ENERGY / np.outer(FACTORS, FACTORS)),
        }
        for label, (factors, back) in settings.items():
            names = []
            for i, part in ((1, slice(0, 2)), (2, slice(2, 4))):
                path = os.path.join(tmp, f"smd{i}-{label.replace(' ', '_')}.h5")
                scaled_copy(os.path.join(S, f"smd{i}_train.h5"), path, factors[part])
                result = workflows.train(path, options=TrainOptions(steps=args.steps), units=args.units, store=store)
                names.append(result.models[0].hash)
            composite_path = os.path.join(tmp, f"composite-{label.replace(' ', '_')}.h5")
            scaled_copy(os.path.join(S, "composite_train.h5"), composite_path, factors)
            _, models = load_models(open_store(store), names)
            errors = fitted_errors(
                models, read_trajectories(composite_path), C_true, back, args.draws, args.transitions
            )
            for fit, (q1, med, q3) in errors.items():
                print(
                    f"{label:12s} {fit:10s} ||C - C_true|| / ||C_true||: median {med:.3e} (quartiles {q1:.3e}, {q3:.3e})"
                )


if __name__ == "__main__":
    main()

"""Error of the fitted constant C against the number of transitions, Euler vs RK4 fit.

    python benchmarks/coupling_accuracy.py [--draws 10] [--counts 4,16,64,256] [--steps 20000]

Two settings on the paper's two-subsystem system (sample_data/): the exact subsystem
models in float64 (what the estimator itself can do), and submodels trained with
phctl's defaults on sample_data/smd{1,2}_train.h5 (what a user gets). Transitions are
drawn from sample_data/composite_train.h5. Prints the median and quartiles over the
draws of max_ij |C_fit - C_true|.
"""

from __future__ import annotations

import argparse

import jax
import numpy as np

from phctl.coupling import estimate_coupling
from phctl.data import sample_transitions
from phctl.io.hdf5 import read_trajectories
from phctl.models import PHNNConfig
from phctl.systems import system_from_description
from phctl.training import TrainOptions, fit, init_model


def errors(subsystems, data, C_true, counts, draws, dtype):
    out = {}
    for method in ("euler", "rk4"):
        for n in counts:
            errs = []
            for seed in range(draws):
                x, u, xn = sample_transitions(data.states, data.controls, n, seed)
                C = estimate_coupling(
                    subsystems, x.astype(dtype), u.astype(dtype), xn.astype(dtype), data.dt, None, method
                )
                errs.append(np.max(np.abs(C - C_true)))
            out[method, n] = np.percentile(errs, [25, 50, 75])
    return out


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--draws", type=int, default=10)
    ap.add_argument("--counts", default="4,16,64,256")
    ap.add_argument("--steps", type=int, default=20_000)
    args = ap.parse_args()
    counts = [int(c) for c in args.counts.split(",")]
    data = read_trajectories("sample_data/composite_train.h5")
    true = system_from_description(data.meta["system"])
    C_true = np.asarray(true.coupling, np.float64)

    with jax.enable_x64(True):
        true64 = system_from_description(data.meta["system"])
        exact = errors(true64.subsystems, data, C_true, counts, args.draws, np.float64)

    learned = []
    for i in (1, 2):
        d = read_trajectories(f"sample_data/smd{i}_train.h5")
        model = init_model(PHNNConfig(d.state_dim, d.control_dim), 0)
        x, u, xn = (a.astype(np.float32) for a in d.transitions())
        learned.append(fit(model, (x, u, xn), d.dt, TrainOptions(steps=args.steps)).model)
    fitted = errors(learned, data, C_true, counts, args.draws, np.float32)

    print(f"max_ij |C_fit - C_true|: median [25th, 75th percentile] over {args.draws} draws")
    print(f"{'submodels':<10} {'transitions':>11} {'euler (paper)':>32} {'rk4 (default)':>32}")
    for label, res in (("exact f64", exact), ("learned", fitted)):
        for n in counts:
            cells = [f"{q[1]:.2e} [{q[0]:.2e}, {q[2]:.2e}]" for q in (res["euler", n], res["rk4", n])]
            print(f"{label:<10} {n:>11} {cells[0]:>32} {cells[1]:>32}")


if __name__ == "__main__":
    main()

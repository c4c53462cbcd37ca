"""Learning-rate schedules at the paper's cost (20,000 steps, batch 32, peak lr 1e-3).

    python benchmarks/schedules.py [--seeds 5] [--steps 20000]

Trains submodels 1 and 2 on sample_data/ with each schedule and seed and prints the
median and quartiles of the held-out one-step error (sample_data/smd{1,2}_test.h5).
"""

from __future__ import annotations

import argparse

import jax.numpy as jnp
import numpy as np

from phctl.io.hdf5 import read_trajectories
from phctl.metrics import one_step_error
from phctl.models import PHNNConfig
from phctl.training import TrainOptions, fit, init_model


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--steps", type=int, default=20_000)
    args = ap.parse_args()
    print(f"test one-step error: median [25th, 75th percentile] over seeds 0..{args.seeds - 1}, {args.steps} steps")
    print(f"{'submodel':<9} {'constant (paper)':>34} {'cosine (default)':>34}")
    for i in (1, 2):
        tr = read_trajectories(f"sample_data/smd{i}_train.h5")
        te = read_trajectories(f"sample_data/smd{i}_test.h5")
        x, u, xn = (a.astype(np.float32) for a in tr.transitions())
        ts, tu = jnp.asarray(te.states, jnp.float32), jnp.asarray(te.controls, jnp.float32)
        cells = []
        for schedule in ("constant", "cosine"):
            errs = []
            for seed in range(args.seeds):
                opts = TrainOptions(steps=args.steps, seed=seed, schedule=schedule)
                model = fit(init_model(PHNNConfig(2, 1), seed), (x, u, xn), tr.dt, opts).model
                errs.append(float(one_step_error(model, ts, tu, jnp.float32(te.dt))))
            q = np.percentile(errs, [25, 50, 75])
            cells.append(f"{q[1]:.2e} [{q[0]:.2e}, {q[2]:.2e}]")
        print(f"{i:<9} {cells[0]:>34} {cells[1]:>34}")


if __name__ == "__main__":
    main()

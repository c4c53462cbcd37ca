"""Ensembles and devices: ten seeds against one, end to end and in the compiled blocks.

Prints two tables. The first times `phctl train` as a user runs it (a fresh
process: imports, data loading, compilation, training, evaluation, store writes)
for one seed and for `--seeds 0-9` in each mode; the second times the compiled
training blocks alone, in this process, for one model and for ten members, on
one XLA CPU thread as phctl trains such small steps on one device.

    python benchmarks/ensemble_speed.py [--data sample_data/smd1_train.h5] [--steps 20000] [--block-steps 2000] [--repeats 2]
"""

from __future__ import annotations

import argparse
import os

from timing import PHCTL, best_of, process_seconds


def cli_seconds(data: str, steps: int, repeats: int, *extra: str) -> float:
    # A fresh store each run, the compilation cache off: it compiles, as a first run does.
    return process_seconds(
        lambda store: [*PHCTL, "train", "--data", data, "--steps", steps, "--store", store, "-q", *extra],
        repeats=repeats,
    )


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", default="sample_data/smd1_train.h5")
    ap.add_argument("--steps", type=int, default=20_000)
    ap.add_argument("--block-steps", type=int, default=2000)
    ap.add_argument("--repeats", type=int, default=2, help="end-to-end runs of each command; the best is shown")
    args = ap.parse_args()

    cores = len(os.sched_getaffinity(0))
    runs = [
        ("one seed (--seed 0)", ()),
        ("--seeds 0-9 (default: a device per core)", ("--seeds", "0-9")),
        ("--seeds 0-9 --devices 1", ("--seeds", "0-9", "--devices", "1")),
        ("--seeds 0-9 --vectorize", ("--seeds", "0-9", "--vectorize")),
        (f"--seeds 0-9 --vectorize --devices {cores}", ("--seeds", "0-9", "--vectorize", "--devices", str(cores))),
        (f"one seed, --devices {cores} (minibatch split)", ("--devices", str(cores))),
    ]
    timed = [(label, cli_seconds(args.data, args.steps, args.repeats, *extra)) for label, extra in runs]
    one = timed[0][1]
    print(f"phctl train, {args.steps} steps, end to end, best of {args.repeats}")
    print(f"{'run':<46} {'wall s':>8} {'x one seed':>11} {'s per model':>12}")
    for label, seconds in timed:
        models = 10 if "seeds" in label else 1
        print(f"{label:<46} {seconds:>8.1f} {seconds / one:>11.2f} {seconds / models:>12.2f}")

    import dataclasses

    from phctl._runtime.parallel import request_one_thread_for_small_steps

    request_one_thread_for_small_steps(32 * 10)  # as phctl runs ten vectorized members of batch 32 on one device

    import jax
    import numpy as np

    from phctl.io.hdf5 import read_trajectories
    from phctl.models import PHNNConfig
    from phctl.training import TrainOptions, fit, fit_ensemble, init_model

    data = read_trajectories(args.data)
    transitions = [np.asarray(a, np.float32) for a in data.transitions()]
    config = PHNNConfig(data.state_dim, data.control_dim)
    options = TrainOptions(steps=args.block_steps)
    seeds = list(range(10))

    # Each: one timed call, after one that compiles.
    single, _ = best_of(
        lambda: fit(init_model(config, 0), transitions, data.dt, dataclasses.replace(options, seed=0)).model,
        1,
        warmup=1,
    )
    print()
    print(f"compiled blocks only, {args.block_steps} steps, one device")
    print(f"{'run':<46} {'s':>8} {'x one model':>11} {'steps/s/model':>14}")
    print(f"{'one model':<46} {single:>8.2f} {1.0:>11.2f} {args.block_steps / single:>14.0f}")
    for label, vectorize in (("ten members, one after another (bit-identical)", False), ("ten members, vmapped", True)):
        t, _ = best_of(
            lambda vectorize=vectorize: [
                r.model
                for r in fit_ensemble(
                    [init_model(config, s) for s in seeds], transitions, data.dt, options, seeds, vectorize=vectorize
                )
            ],
            1,
            warmup=1,
        )
        print(f"{label:<46} {t:>8.2f} {t / single:>11.2f} {10 * args.block_steps / t:>14.0f}")
    print(f"machine: {cores} cores, {jax.devices()[0].device_kind}, jax {jax.__version__}")


if __name__ == "__main__":
    main()

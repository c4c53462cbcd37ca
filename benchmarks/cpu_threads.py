"""One XLA CPU thread against the default pool, for training steps of each size.

phctl runs one-device training on one XLA thread when a step has at most
``phctl._runtime.parallel.ONE_THREAD_MAX_ROWS`` rows (batch size x vectorized members). This
measures the crossover that constant comes from: the compiled blocks' steps/s for
each batch size in a fresh process with ``PJRT_NPROC=1`` and with the default pool
(one thread per core), and ``phctl train`` end to end as phctl chooses against the
default pool forced with ``PJRT_NPROC=<cores>``.

    python benchmarks/cpu_threads.py [--batch-sizes 32,128,512,1024,2048] [--repeats 3]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

from timing import PHCTL, best_of, process_env, process_seconds


def worker(args) -> None:
    """Print the compiled blocks' steps/s per batch size, on the thread setting this process started with."""
    import jax.numpy as jnp

    from phctl.io.hdf5 import read_trajectories
    from phctl.models import PHNNConfig
    from phctl.training import TrainOptions, fit, init_model

    data = read_trajectories(args.data)
    x, u, xn = (jnp.asarray(a, jnp.float32) for a in data.transitions())
    config = PHNNConfig(data.state_dim, data.control_dim)
    rates = {}
    for b in map(int, args.batch_sizes.split(",")):
        options = TrainOptions(steps=max(200, 200_000 // b), batch_size=b)
        best, _ = best_of(
            lambda o=options: fit(init_model(config, 0), (x, u, xn), data.dt, o).model, args.repeats, warmup=1
        )  # the warm-up call compiles
        rates[b] = options.steps / best
    print(json.dumps(rates))


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", default="sample_data/smd1_train.h5")
    ap.add_argument("--batch-sizes", default="32,128,512,1024,2048")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.worker:
        worker(args)
        return
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1

    def env(threads):
        """XLA's default pool, or THREADS threads; the compilation cache off (process_env)."""
        return {"NPROC": None, "PJRT_NPROC": None if threads is None else str(threads)}

    def rates(threads):
        out = subprocess.run(
            [
                sys.executable,
                __file__,
                "--data",
                args.data,
                "--batch-sizes",
                args.batch_sizes,
                "--repeats",
                str(args.repeats),
                "--worker",
            ],
            env=process_env(env(threads)),
            check=True,
            capture_output=True,
            text=True,
        ).stdout
        return {int(k): v for k, v in json.loads(out.strip().splitlines()[-1]).items()}

    one, pool = rates(1), rates(cores)

    def end_to_end(threads):
        return process_seconds(
            lambda store: [*PHCTL, "train", "--data", args.data, "--store", store, "-q"],
            env=env(threads),
            repeats=args.repeats,
        )

    chosen, forced = end_to_end(None), end_to_end(cores)

    print(f"compiled blocks, steps/s (best of {args.repeats}); {cores} cores")
    print(f"{'batch':>6} {'1 thread':>10} {f'{cores} threads':>10} {'1 / pool':>9}")
    for b in one:
        print(f"{b:>6} {one[b]:>10.0f} {pool[b]:>10.0f} {one[b] / pool[b]:>8.2f}x")
    print()
    print(f"phctl train, 20,000 steps, end to end (best of {args.repeats})")
    print(f"{'as phctl chooses (1 thread at batch 32)':<44} {chosen:>7.2f} s")
    print(f"{f'PJRT_NPROC={cores} (the default pool)':<44} {forced:>7.2f} s")


if __name__ == "__main__":
    main()

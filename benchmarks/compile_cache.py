"""What the persistent compilation cache saves: the same commands with the cache off, cold and warm.

Each command runs as a user runs it (a fresh process). "cold" starts from an empty
cache directory and fills it; "warm" is the next run, which finds every compiled
program there.

    python benchmarks/compile_cache.py [--steps 2000] [--repeats 3]
"""

from __future__ import annotations

import argparse
import os
import tempfile

from timing import PHCTL, process_seconds


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as work:
        store = os.path.join(work, "store")
        train = [
            *PHCTL,
            "train",
            "--data",
            "sample_data/smd1_train.h5",
            "--steps",
            str(args.steps),
            "--store",
            store,
            "-q",
            "--name",
            "m",
        ]
        rollout = [*PHCTL, "rollout", "m", "--data", "sample_data/smd1_test.h5", "--store", store, "--json"]
        process_seconds(train)  # the model rollout needs
        rows = []
        for label, command in ((f"train --steps {args.steps}", train), ("rollout", rollout)):
            off = process_seconds(command, repeats=args.repeats)
            cold, warm = [], []
            for r in range(args.repeats):
                cache = os.path.join(work, f"cache-{label}-{r}")
                # This cache directory, explicitly: never the user's ~/.cache/phctl/jax.
                cold.append(process_seconds(command, env={"PHCTL_COMPILATION_CACHE": cache}))
                warm.append(process_seconds(command, env={"PHCTL_COMPILATION_CACHE": cache}))
            rows.append((label, off, min(cold), min(warm)))
    print(f"{'command':<22} {'cache off':>10} {'cold':>8} {'warm':>8} {'warm/off':>9}")
    for label, off, cold, warm in rows:
        print(f"{label:<22} {off:>9.2f}s {cold:>7.2f}s {warm:>7.2f}s {warm / off:>9.2f}")
    print(f"best of {args.repeats}; {len(os.sched_getaffinity(0))} cores")


if __name__ == "__main__":
    main()

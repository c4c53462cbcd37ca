"""Does a warm compilation cache help a train on another recording of the same shapes?

A model with units (data far from order one, standardised by ``--units auto``) holds its
units as arrays (``PHNN.units``); before 2026-12-21 they were Python constants of its static
config, compiled into every program, so a recording in other units compiled everything again.
This script trains, in fresh processes sharing one cache directory: recording A (cold: fills
the cache), A again (warm), then B, a recording of the same shapes in other units, twice.
The same for two recordings of order one (no units: the programs do not depend on the data).

    python benchmarks/cache_across_data.py [--steps 1000]
"""

from __future__ import annotations

import argparse
import os
import tempfile

import h5py
import numpy as np
from timing import PHCTL, process_seconds


def scaled(source: str, path: str, factor: float) -> None:
    with h5py.File(source) as f, h5py.File(path, "w") as g:
        for key in f:
            if key == "states":
                g[key] = np.asarray(f[key]) * factor
            else:
                f.copy(key, g)
        g.attrs.update(f.attrs)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=1000)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as work:
        rows = []
        for label, (fa, fb) in (("in pixels (units)", (100.0, 130.0)), ("of order one (no units)", (1.0, 1.3))):
            a, b = os.path.join(work, f"a{fa}.h5"), os.path.join(work, f"b{fb}.h5")
            scaled("sample_data/smd1_train.h5", a, fa)
            scaled("sample_data/smd1_train.h5", b, fb)
            cache = os.path.join(work, f"cache-{fa}")
            times = []
            for data in (a, a, b, b):
                command = [*PHCTL, "train", "--data", data, "--steps", str(args.steps), "--store",
                           os.path.join(work, "store"), "-q"]  # fmt: skip
                times.append(process_seconds(command, env={"PHCTL_COMPILATION_CACHE": cache}))
            rows.append((label, *times))
    print(f"{'recordings':<26} {'A cold':>8} {'A warm':>8} {'B first':>8} {'B again':>8}")
    for label, *times in rows:
        print(f"{label:<26} " + " ".join(f"{t:>7.2f}s" for t in times))
    print(f"one run each; {len(os.sched_getaffinity(0))} cores")


if __name__ == "__main__":
    main()

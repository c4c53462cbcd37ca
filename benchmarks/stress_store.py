"""Stress the store with real processes, kills and hostile files; report counts.

    python benchmarks/stress_store.py [--workers 8] [--rounds 3] [--bad-inputs 200] [--seed 0]

Each round starts WORKERS `phctl train` processes on one store (half writing the
same name), a `phctl store gc` loop beside them, and kills a random half of the
trainers with SIGKILL at random moments. Afterwards every object must verify and
decode, every name must reach an object, and each killed run must succeed when
rerun with --resume. Then BAD_INPUTS malformed HDF5 files go through `phctl
rollout`, each of which must end in one line on stderr and a documented exit code.
"""

from __future__ import annotations

import argparse
import random
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import h5py
import numpy as np

PHCTL = [sys.executable, "-m", "phctl"]
S1 = "spring-mass-damper:m=1,k=1.2,b=1.7"


def run(*args, **kw):
    return subprocess.run([*PHCTL, *map(str, args)], capture_output=True, text=True, **kw)


def bad_file(path: Path, rng: random.Random) -> None:
    with h5py.File(path, "w") as f:
        choice = rng.randrange(7)
        shape = tuple(rng.randrange(0, 4) for _ in range(rng.randrange(0, 5)))
        if choice == 0:
            f["other"] = np.zeros(3)
        elif choice == 1:
            f["states"] = np.full(shape or (1,), np.nan)
        elif choice == 2:
            f["states"] = np.zeros(shape or (2, 2))
        elif choice == 3:
            f["states"] = np.zeros((2, 5, 2))
            f["controls"] = np.zeros((rng.randrange(1, 4), rng.randrange(1, 6), 1))
        elif choice == 4:
            f["states"] = np.array([[[b"x"]]])
        elif choice == 5:
            f["states"] = np.zeros((2, 5, 2))
        else:
            f["states"] = np.zeros((2, 5, 2))
            f.attrs["dt"] = rng.choice([0.0, -1.0, float("nan"), float("inf")])
        if choice in (1, 2, 4):
            f.attrs["dt"] = 0.01
    if rng.random() < 0.3:
        raw = path.read_bytes()
        path.write_bytes(raw[: rng.randrange(len(raw))])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--workers", type=int, default=8)
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--bad-inputs", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    rng = random.Random(args.seed)
    counts = dict(
        processes=0,
        killed=0,
        resumed_ok=0,
        objects_verified=0,
        names_checked=0,
        bad_inputs=0,
        bad_inputs_clean=0,
        lost=0,
    )
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        data = tmp / "d.h5"
        run("simulate", data, "-s", S1, "--trajectories", "10", "--steps", "100", check=True)
        store = tmp / "store"
        for rnd in range(args.rounds):
            jobs = []
            for w in range(args.workers):
                cmd = [
                    "train",
                    "--data",
                    data,
                    "--steps",
                    "3000",
                    "--seed",
                    rng.randrange(4),
                    "--store",
                    store,
                    "-q",
                    "--checkpoint-every",
                    "500",
                    "--name",
                    "shared" if w % 2 else f"w{rnd}-{w}",
                ]
                jobs.append(
                    (
                        cmd,
                        subprocess.Popen(
                            [*PHCTL, *map(str, cmd)], stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True
                        ),
                    )
                )
                counts["processes"] += 1
            doomed = set(rng.sample(range(args.workers), args.workers // 2))
            kill_at = {i: time.time() + rng.uniform(1, 12) for i in doomed}
            while any(p.poll() is None for _, p in jobs):
                for i, (_, p) in enumerate(jobs):
                    if i in kill_at and time.time() >= kill_at[i] and p.poll() is None:
                        p.send_signal(signal.SIGKILL)
                        counts["killed"] += 1
                run("store", "gc", "--store", store)
                counts["processes"] += 1
                time.sleep(0.3)
            for cmd, p in jobs:
                if p.returncode != 0:
                    r = run(*cmd, "--resume")
                    counts["processes"] += 1
                    counts["resumed_ok"] += r.returncode == 0
                    counts["lost"] += r.returncode != 0
            v = run("store", "verify", "--store", store)
            counts["lost"] += v.returncode != 0
            ls = run("store", "ls", "--store", store, "--json")
            rows = [r for r in ls.stdout.splitlines() if r.strip()]
            counts["objects_verified"] += len(rows)
            counts["names_checked"] += sum(len(__import__("json").loads(r)["names"]) for r in rows)
        for i in range(args.bad_inputs):
            p = tmp / f"bad{i}.h5"
            bad_file(p, rng)
            r = run("rollout", "shared", "--data", p, "--store", store)
            counts["bad_inputs"] += 1
            ok = r.returncode in (3, 7) and len(r.stderr.strip().splitlines()) == 1 and "Traceback" not in r.stderr
            counts["bad_inputs_clean"] += ok
            counts["lost"] += not ok
    width = max(map(len, counts))
    for k, v in counts.items():
        print(f"{k:<{width}}  {v}")
    sys.exit(1 if counts["lost"] else 0)


if __name__ == "__main__":
    main()

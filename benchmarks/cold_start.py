"""Cold start: whole-process wall time of phctl's commands, and how many XLA programs each compiles.

Each command runs as a user runs it, a fresh process: with the persistent compilation cache
off ("off"), and with a warm cache ("warm": the second run on a cache directory of its own).
Every figure is the median of ``--repeats`` runs. ``--against SRC`` also times the phctl
source tree SRC (e.g. a ``git worktree`` of an older commit) in the same run, interleaved
with this tree's runs, so that the two are compared on the same machine state. Each tree makes
its own models and data with its own phctl, so that every command, ``fit-coupling`` and ``bound``
included, compares with trees whose store objects this one's would not read.

    python benchmarks/cold_start.py [--repeats 3] [--against /tmp/base] [--only train,bound]

The programs are counted from JAX's compile log (tests/scripts/count_compiles.py), with
the cache off. ``train --steps 20000`` also reports the training loop's own time, as
phctl prints it ("trained N steps in S s"), to compare with the whole process.

The row "a second recording in other units" is the warm path a lab takes from
its second recording of a rig on: the sample recording in one set of units trains first, in a
process that fills a fresh cache; then the same shapes in other units (every coordinate, the
input and time rescaled; ``--units standardise`` for both, so that both models hold units) train
in a new process on that cache ("warm"), and with the cache off ("off"). Issue 40's target: the
warm process within the loop's own time + 2 s, and at most 10.2 s.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import statistics
import subprocess
import sys
import tempfile
import time

from timing import PHCTL, process_env

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
COUNT = os.path.join(ROOT, "tests", "scripts", "count_compiles.py")
S = os.path.join(ROOT, "sample_data")
S1 = "spring-mass-damper:m=1,k=1.2,b=1.7"
S2 = "spring-mass-damper:m=1,k=1.5,b=1.7"


def run(argv, src: str, env: dict | None = None) -> tuple[float, str]:
    """(wall seconds, stderr) of one fresh process of phctl from source tree ``src``.

    It runs in ``src``: ``python -m`` puts its working directory first on the module path,
    ahead of PYTHONPATH (before 2026-12-21 every tree ran in this one, so ``--against`` timed
    this tree twice; :func:`check_tree` now makes sure)."""
    child = process_env({**(env or {}), "PYTHONPATH": src})
    start = time.perf_counter()
    done = subprocess.run([str(a) for a in argv], capture_output=True, text=True, env=child, cwd=src)
    elapsed = time.perf_counter() - start
    if done.returncode != 0:
        raise RuntimeError(f"{' '.join(map(str, argv))}: exit {done.returncode}\n{done.stderr[-2000:]}")
    return elapsed, done.stderr


def check_tree(src: str) -> None:
    """Fail unless a process run as :func:`run` runs it imports phctl from ``src``."""
    child = process_env({"PYTHONPATH": src})
    where = subprocess.run(
        [sys.executable, "-c", "import phctl; print(phctl.__file__)"],
        capture_output=True,
        text=True,
        env=child,
        cwd=src,
    ).stdout.strip()
    if not os.path.realpath(where).startswith(os.path.realpath(src) + os.sep):
        raise RuntimeError(f"a process for {src} imports phctl from {where}")


def programs(args, src: str) -> list[str]:
    child = process_env({"PYTHONPATH": src})
    done = subprocess.run([sys.executable, COUNT, *map(str, args)], capture_output=True, text=True, env=child)
    return json.loads(done.stdout.strip().splitlines()[-1])["programs"]


def setup(work: str, src: str) -> None:
    """Models and data the commands need: two submodels, a pair and a 10-part chain, made by the
    phctl of the tree ``src`` (each tree reads the store objects of its own version)."""
    store = os.path.join(work, "store")
    steps = ["--store", store, "-q"]
    for args in (
        ["chain-coupling", "10", f"{work}/C10.npy"],
        ["simulate", f"{work}/chain.h5", "-s", f"9*{S1}", "-s", S2, "--coupling", f"{work}/C10.npy",
         "--trajectories", "8", "--steps", "500", "--control", "sine", "--control-on", "10", "--seed", "1"],
        ["train", "--data", f"{S}/smd1_train.h5", "--steps", "300", "--name", "sub1", *steps],
        ["train", "--data", f"{S}/smd2_train.h5", "--steps", "300", "--name", "sub2", *steps],
        ["compose", "sub1", "sub2", "--coupling", f"{S}/coupling.npy", "--name", "pair", "--store", store],
        ["compose", *["sub1"] * 9, "sub2", "--coupling", f"{work}/C10.npy", "--name", "chain", "--store", store],
        # the same without H's quadratic part (see tree_argv): models like those of trees before 2026-12-18
        ["train", "--data", f"{S}/smd1_train.h5", "--steps", "300", "--no-quadratic", "--name", "lin1", *steps],
        ["train", "--data", f"{S}/smd2_train.h5", "--steps", "300", "--no-quadratic", "--name", "lin2", *steps],
        ["compose", *["lin1"] * 9, "lin2", "--coupling", f"{work}/C10.npy", "--name", "lin-chain", "--store", store],
    ):  # fmt: skip
        run([*PHCTL, *tree_argv(args, src)], src)


def commands(work: str) -> dict[str, list[str]]:
    store = os.path.join(work, "store")
    return {
        "train --steps 20000": ["train", "--data", f"{S}/smd1_train.h5", "--steps", "20000", "--store",
                                os.path.join(work, "t")],
        "train --steps 1000": ["train", "--data", f"{S}/smd1_train.h5", "--steps", "1000", "--store",
                               os.path.join(work, "t")],
        # H without its quadratic part, as every tree before 2026-12-18 trained by default
        # (in such a tree, which lacks the option, it runs without it: see tree_argv)
        "train --steps 20000 --no-quadratic": ["train", "--data", f"{S}/smd1_train.h5", "--steps", "20000",
                                               "--no-quadratic", "--store", os.path.join(work, "t")],
        "train --steps 1000 --no-quadratic": ["train", "--data", f"{S}/smd1_train.h5", "--steps", "1000",
                                              "--no-quadratic", "--store", os.path.join(work, "t")],
        "fit-coupling of a pair": ["fit-coupling", "sub1", "sub2", "--data", f"{S}/composite_train.h5",
                                   "--store", store, "-q"],
        "bound of a 10-part chain": ["bound", "chain", "--data", f"{work}/chain.h5", "--store", store, "--json"],
        "rollout of a 10-part chain": ["rollout", "chain", "--data", f"{work}/chain.h5", "--store", store, "--json"],
        "rollout of one 2-D model": ["rollout", "sub1", "--data", f"{S}/smd1_test.h5", "--store", store, "--json"],
        "fit-coupling of a pair, no quadratic": ["fit-coupling", "lin1", "lin2", "--data", f"{S}/composite_train.h5",
                                                 "--store", store, "-q"],
        "bound of a 10-part chain, no quadratic": ["bound", "lin-chain", "--data", f"{work}/chain.h5", "--store",
                                                   store, "--json"],
        "rollout of a 10-part chain, no quadratic": ["rollout", "lin-chain", "--data", f"{work}/chain.h5", "--store",
                                                     store, "--json"],
        "rollout of one 2-D model, no quadratic": ["rollout", "lin1", "--data", f"{S}/smd1_test.h5", "--store", store,
                                                   "--json"],
    }  # fmt: skip


SECOND = "train --steps 20000, a second recording in other units"


def in_units(source: str, out: str, factors: list[float], input_factor: float, time_factor: float) -> None:
    """``source``'s recording in other units: each coordinate, the input and time by a factor."""
    import h5py
    import numpy as np

    with h5py.File(source) as f, h5py.File(out, "w") as g:
        for key in f:
            if key == "states":
                g[key] = np.asarray(f[key]) * np.asarray(factors)
            elif key == "controls":
                g[key] = np.asarray(f[key]) * input_factor
            else:
                f.copy(key, g)
        g.attrs.update(f.attrs)
        g.attrs["dt"] = float(f.attrs["dt"]) * time_factor


def second_recording(work: str, repeats: int, caches: str, trees: dict[str, str]) -> dict:
    """The row SECOND, for each tree (interleaved runs, so that the trees see the same machine):
    medians of the second recording's whole process, warm (after the first recording filled the
    cache) and off, and of its training loop, warm."""
    first, second = os.path.join(work, "first.h5"), os.path.join(work, "second.h5")
    in_units(f"{S}/smd1_train.h5", first, [1000.0, 0.01], 50.0, 1.0)
    in_units(f"{S}/smd1_train.h5", second, [1e-3, 400.0], 0.2, 0.1)

    def argv(data: str, tree: str) -> list[str]:
        return ["train", "--data", data, "--steps", "20000", "--units", "standardise", "--store",
                os.path.join(work, f"t2-{tree}")]  # fmt: skip

    row: dict = {"command": SECOND}
    for tree, src in trees.items():
        row[f"{tree} programs"] = len(programs(argv(second, tree), src))
    off: dict = {t: [] for t in trees}
    warm: dict = {t: [] for t in trees}
    loops: dict = {t: [] for t in trees}
    for r in range(repeats):
        for tree, src in trees.items():
            off[tree].append(run([*PHCTL, *argv(second, tree)], src)[0])
            cache = f"{caches}-{tree}-{r}"
            run([*PHCTL, *argv(first, tree)], src, {"PHCTL_COMPILATION_CACHE": cache})  # the first recording fills it
            seconds, err = run([*PHCTL, *argv(second, tree)], src, {"PHCTL_COMPILATION_CACHE": cache})
            warm[tree].append(seconds)
            loops[tree].append(loop_seconds(err))
    for tree in trees:
        row[f"{tree} off"], row[f"{tree} warm"] = statistics.median(off[tree]), statistics.median(warm[tree])
        row[f"{tree} loop"] = statistics.median([s for s in loops[tree] if s is not None])
        row[f"{tree} warm - loop"] = row[f"{tree} warm"] - row[f"{tree} loop"]
        row[f"{tree} meets issue 40"] = row[f"{tree} warm - loop"] <= 2.0 and row[f"{tree} warm"] <= 10.2
    return row


def tree_argv(argv: list[str], src: str) -> list[str]:
    """``argv`` for the tree ``src``: without ``--no-quadratic`` where that tree's train has no
    such option (before 2026-12-18 H had no quadratic part, so its default is what the option asks)."""
    if "--no-quadratic" not in argv:
        return argv
    with open(os.path.join(src, "phctl", "cli", "train.py")) as f:
        known = "no-quadratic" in f.read()
    return argv if known else [a for a in argv if a != "--no-quadratic"]


def loop_seconds(stderr: str) -> float | None:
    m = re.search(r"trained \d+ steps in ([0-9.]+) s", stderr)
    return float(m.group(1)) if m else None


def time_command(label: str, argvs: dict[str, list[str]], trees: dict[str, str], repeats: int, caches: str) -> dict:
    """One row: each tree's programs, and its medians with the cache off and warm (interleaved
    runs, so that the trees see the same machine); ``argvs`` are each tree's arguments."""
    row: dict = {"command": label}
    argvs = {tree: tree_argv(argvs[tree], src) for tree, src in trees.items()}
    for tree, src in trees.items():
        compiled = programs(argvs[tree], src)
        row[f"{tree} programs"] = len(compiled)
        if tree == "this":
            row["this names"] = compiled
    off: dict = {t: [] for t in trees}
    warm: dict = {t: [] for t in trees}
    loops: dict = {t: [] for t in trees}
    for r in range(repeats):
        for tree, src in trees.items():
            seconds, err = run([*PHCTL, *argvs[tree]], src)
            off[tree].append(seconds)
            loops[tree].append(loop_seconds(err))
            cache = f"{caches}-{tree}-{r}"
            run([*PHCTL, *argvs[tree]], src, {"PHCTL_COMPILATION_CACHE": cache})  # fills it
            warm[tree].append(run([*PHCTL, *argvs[tree]], src, {"PHCTL_COMPILATION_CACHE": cache})[0])
    for tree in trees:
        row[f"{tree} off"] = statistics.median(off[tree])
        row[f"{tree} warm"] = statistics.median(warm[tree])
        if loops[tree][0] is not None:
            row[f"{tree} loop"] = statistics.median(loops[tree])
    return row


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--against", help="another phctl source tree, timed in the same run")
    ap.add_argument("--only", help="time only the commands whose label contains this (e.g. train; "
                    "several, comma-separated: any of them)")  # fmt: skip
    args = ap.parse_args()
    trees = {"this": ROOT, **({"against": os.path.abspath(args.against)} if args.against else {})}
    for src in trees.values():
        check_tree(src)

    def chosen(label: str) -> bool:
        return not args.only or any(part in label for part in args.only.split(","))

    with tempfile.TemporaryDirectory() as work:
        per_tree = {}
        labels = [label for label in commands(work) if chosen(label)]
        for tree, src in trees.items():
            os.makedirs(os.path.join(work, tree))
            if labels:  # the models and data of the other rows (the second recording's row needs none)
                setup(os.path.join(work, tree), src)
            per_tree[tree] = commands(os.path.join(work, tree))
        rows = []
        for label in labels:
            argvs = {tree: per_tree[tree][label] for tree in trees}
            row = time_command(label, argvs, trees, args.repeats, os.path.join(work, f"cache-{len(rows)}"))
            rows.append(row)
            print(json.dumps(row), flush=True)
        if chosen(SECOND):
            row = second_recording(os.path.join(work, "this"), args.repeats, os.path.join(work, "cache-second"), trees)
            rows.append(row)
            print(json.dumps(row), flush=True)
    head = f"{'command':<28}" + "".join(f" {t + ' ' + k:>16}" for t in trees for k in ("programs", "off s", "warm s"))
    print(head)
    for row in rows:
        cells = "".join(
            f" {row[f'{t} programs']:>16d} {row[f'{t} off']:>16.2f} {row[f'{t} warm']:>16.2f}" for t in trees
        )
        print(f"{row['command']:<28}{cells}")
        for t in trees:
            if row["command"] == SECOND and f"{t} loop" in row:  # its loop was timed in the warm process
                print(f"{'':<28} {t}: training loop {row[f'{t} loop']:.2f} s of the warm {row[f'{t} warm']:.2f} s")
            elif f"{t} loop" in row:
                print(f"{'':<28} {t}: training loop {row[f'{t} loop']:.2f} s of {row[f'{t} off']:.2f} s")
    print(f"medians of {args.repeats}; {len(os.sched_getaffinity(0))} cores")


if __name__ == "__main__":
    main()

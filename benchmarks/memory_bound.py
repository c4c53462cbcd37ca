"""Peak memory of `phctl rollout` and `phctl estimate` of an ensemble composite, by `--max-memory`.

    python benchmarks/memory_bound.py [--parts 100] [--members 10] [--trajectories 16] [--steps 1000]
                                      [--states 64] [--estimate-steps 500] [--bounds 64G,256M,128M]
                                      [--work DIR] [--src TREE] [--calibrate K1,K2 [--calibrate-members M1,M2]]

Builds through the CLI in a fresh store (under ``--work``, default a temporary directory): two
part ensembles of ``--members`` seeds (trained for a few steps on small simulated sets, the
weights do not matter for memory; calibrated on a held-out share, which ``estimate`` needs),
the paper-style chain of ``--parts`` (part ensemble 1 x (parts - 1), then part ensemble 2,
``coupling = "chain"``) composed by ``phctl compose --spec`` into an ensemble of composites,
and test data simulated from the same file (``--trajectories`` x ``--steps``, unforced).

Then for each bound of ``--bounds`` (the first should hold everything: one chunk) it runs, in
a fresh process each (compilation cache off),

- ``phctl rollout CHAIN --data TEST.h5 --json --max-memory B`` and
- ``phctl estimate CHAIN --states K --steps T --json --max-memory B``,

and prints the peak resident set of the process (``ru_maxrss`` from ``wait4``), its wall time,
the chunks it ran in, and how far its figures lie from the first bound's. ``--src TREE`` runs
another source tree's phctl, and a bound ``none`` passes no flag (a phctl from before
``--max-memory``). A process's peak also holds JAX, the compiler's peak and the data and
results, so below some chunk it no longer falls.

With ``--calibrate K1,K2,...`` it measures instead, in this process, what a chunk of K
trajectories adds to the peak: each chunk size's program compiled first, then the peak resident
set reset (``/proc/self/clear_refs``; glibc made to give freed memory back) and
``summarise_members`` (rollout's predictions) and ``estimate_errors`` run over the same
trajectories in chunks of K, for ensembles of the first ``--calibrate-members`` members. The
growth of the peak with K, in bytes per trajectory and predicted state coordinate, is what
``phctl.ensemble.rollout_bytes`` and ``estimate_bytes`` must cover.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from timing import PHCTL, process_env

S1 = "spring-mass-damper:m=1,k=1.2,b=1.7"
S2 = "spring-mass-damper:m=1,k=1.5,b=1.7"
CHUNKS = re.compile(r"predict (\d+) chunks of (\d+)")


def phctl(env: dict[str, str], *args: object) -> str:
    """Run phctl (setup, unmeasured); its stdout, or exit with its stderr."""
    done = subprocess.run([*PHCTL, *map(str, args)], capture_output=True, text=True, env=env)
    if done.returncode != 0:
        sys.exit(f"phctl {' '.join(map(str, args))} failed ({done.returncode}):\n{done.stderr}")
    return done.stdout


def measured(env: dict[str, str], *args: object) -> tuple[float, float, str, str]:
    """(peak resident set in GiB, wall seconds, stdout, stderr) of one phctl process."""
    with tempfile.TemporaryFile("w+") as out, tempfile.TemporaryFile("w+") as err:
        start = time.perf_counter()
        child = subprocess.Popen([*PHCTL, *map(str, args)], stdout=out, stderr=err, env=env)
        _, status, usage = os.wait4(child.pid, 0)
        wall = time.perf_counter() - start
        child.returncode = os.waitstatus_to_exitcode(status)
        out.seek(0)
        err.seek(0)
        stdout, stderr = out.read(), err.read()
    if child.returncode != 0:
        sys.exit(f"phctl {' '.join(map(str, args))} failed ({child.returncode}):\n{stderr}")
    return usage.ru_maxrss / 2**20, wall, stdout, stderr  # ru_maxrss is in KiB on Linux


def chain_file(path: Path, parts: int) -> None:
    path.write_text(
        'coupling = "chain"\n'
        f'[[subsystem]]\nspec = "{S1}"\nmodel = "sub1"\ncount = {parts - 1}\n'
        f'[[subsystem]]\nspec = "{S2}"\nmodel = "sub2"\n'
    )


def resident() -> tuple[float, float]:
    """(resident set, its peak since the last reset) of this process, in bytes."""
    found = dict(line.split(":", 1) for line in Path("/proc/self/status").read_text().splitlines() if ":" in line)
    return tuple(float(found[k].split()[0]) * 1024 for k in ("VmRSS", "VmHWM"))  # type: ignore[return-value]


def chunk_peak(fn) -> float:
    """What ``fn()`` adds to this process's peak resident set, in bytes."""
    import gc

    gc.collect()
    Path("/proc/self/clear_refs").write_text("5")  # the peak starts again from the resident set
    before, _ = resident()
    fn()
    return resident()[1] - before


def calibrate(args, work: Path, sizes: list[int]) -> None:
    import numpy as np

    from phctl.ensemble import estimate_errors, stack_members, summarise_members
    from phctl.io.hdf5 import read_trajectories
    from phctl.io.models import load_models
    from phctl.io.store import open_store

    (_,), (whole,) = load_models(open_store(work / "store"), ["chain"])
    traj = read_trajectories(work / "test.h5")
    count = max(sizes)
    states = np.asarray(traj.states[:count], np.float32)
    controls = np.asarray(traj.controls_or_zeros(whole.control_dim)[:count], np.float32)
    x0 = np.random.default_rng(0).normal(size=(count, states.shape[-1])) * 0.5
    ones = np.ones(states.shape[-1])
    T, n = states.shape[1] - 1, states.shape[-1]
    print(f"a {args.parts}-part chain ({n} coordinates), {count} trajectories, float32; what a chunk of K "
          "adds to the peak resident set, in this process")  # fmt: skip
    print("| program | members | steps | K | peak growth MiB | per trajectory, bytes per state coordinate |")
    print("| --- | ---: | ---: | ---: | ---: | ---: |")
    slopes: dict[str, list[tuple[int, float]]] = {}
    for M in [int(m) for m in args.calibrate_members.split(",")] if args.calibrate_members else [whole.size]:
        ensemble = whole if M == whole.size else stack_members([whole.member(i) for i in range(M)])
        runs = {
            "rollout": (lambda k, e=ensemble, s=states, c=controls: summarise_members(e, s, c, traj.dt, chunk=k), T),
            "estimate": (
                lambda k, e=ensemble, x=x0: estimate_errors(e, x, traj.dt, args.estimate_steps, ones, ones, chunk=k),
                args.estimate_steps,
            ),
        }
        for what, (fn, steps) in runs.items():
            if what == args.skip:
                continue
            unit = (steps + 1) * n  # state coordinates of one trajectory
            points = []
            for k in sorted(sizes):
                # compile the chunk's program (and fault in what the first call touches), then measure
                if what == "rollout":
                    summarise_members(ensemble, states[:k], controls[:k], traj.dt, chunk=k)
                else:
                    estimate_errors(ensemble, x0[:k], traj.dt, steps, ones, ones, chunk=k)
                grown = chunk_peak(lambda k=k, fn=fn: fn(k))
                points.append((k, grown))
                print(f"| {what} | {M} | {steps} | {k} | {grown / 2**20:.0f} | {grown / (k * unit):.0f} |")
            ks, peaks = np.array(points, float).T
            if len(ks) > 1:
                slope = np.polyfit(ks, peaks, 1)[0] / unit
                slopes.setdefault(what, []).append((M, slope))
                print(f"| {what}: slope of the peak against K | {M} | | | | {slope:.0f} |")
    for what, found in slopes.items():
        text = ", ".join(
            f"{slope:.0f} bytes at {M} members ({slope / (4 * M):.2f} x 4 bytes a member)" for M, slope in found
        )
        if len(found) > 1:
            (m0, s0), (m1, s1) = found[0], found[-1]
            per_member = (s1 - s0) / (m1 - m0)
            text += f"; a line through them: {per_member:.1f} bytes a member + {s0 - per_member * m0:.1f}"
        print(f"{what}: per trajectory and state coordinate, {text}")
    print(f"\nload average {os.getloadavg()[0]:.1f} at the end; {os.cpu_count()} CPUs")


def farthest(figures: dict, reference: dict) -> float:
    """The largest relative difference between the float figures of two JSON outputs (members'
    included); max_power_violation, a difference of nearly equal terms about 0, is left out."""
    worst = 0.0
    for key, ref in reference.items():
        if key == "max_power_violation":
            continue
        if key == "members":
            for a, b in zip(figures[key], ref):
                worst = max(worst, farthest(a, b))
        elif isinstance(ref, float):
            worst = max(worst, abs(figures[key] - ref) / max(abs(ref), 1e-300))
    return worst


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--parts", type=int, default=100)
    ap.add_argument("--members", type=int, default=10)
    ap.add_argument("--trajectories", type=int, default=16)
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--states", type=int, default=64, help="estimate's initial states")
    ap.add_argument("--estimate-steps", type=int, default=500)
    ap.add_argument(
        "--bounds", default="64G,256M,128M", help="--max-memory values ('none': no flag); the first holds all"
    )
    ap.add_argument("--work", type=Path, default=None, help="keep the files here (default: a temporary directory)")
    ap.add_argument("--src", type=Path, default=None, help="run phctl from this source tree (PYTHONPATH)")
    ap.add_argument("--skip", choices=("rollout", "estimate"), default=None)
    ap.add_argument("--calibrate", default=None, help="chunk sizes K1,K2,...: measure a chunk's peak in-process")
    ap.add_argument(
        "--calibrate-members", default=None, help="with --calibrate: ensembles of the first M1,M2,... members"
    )
    args = ap.parse_args()
    if args.calibrate and "MALLOC_MMAP_THRESHOLD_" not in os.environ:
        # Every array of more than 64 KiB its own mapping, given back when freed: without this,
        # glibc keeps freed memory for the next chunk, and the resident set undercounts its peak.
        os.execve(sys.executable, [sys.executable, *sys.argv], {**os.environ, "MALLOC_MMAP_THRESHOLD_": "65536"})
    with tempfile.TemporaryDirectory() as tmp:
        work = args.work or Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        run(args, work.resolve())


def run(args, work: Path) -> None:
    env = process_env({"PHCTL_STORE": str(work / "store")})
    if args.src is not None:
        env["PYTHONPATH"] = str(args.src.resolve())
    t0 = time.perf_counter()
    seeds = f"0-{args.members - 1}"
    test = work / "test.h5"
    if not (work / "store" / "refs" / "chain").exists():
        for name, spec, extra in (("s1", S1, []), ("s2", S2, ["--control", "sine", "--seed", "1"])):
            phctl(env, "simulate", work / f"{name}.h5", "-s", spec, "--trajectories", 8, "--steps", 50, *extra)
        for name, data in (("sub1", "s1"), ("sub2", "s2")):
            phctl(env, "train", "--data", work / f"{data}.h5", "--steps", 20, "--seeds", seeds,
                  "--val-fraction", 0.25, "--name", name, "-q")  # fmt: skip
        chain_file(work / "chain.toml", args.parts)
        phctl(env, "compose", "--spec", work / "chain.toml", "--name", "chain")
        phctl(env, "simulate", test, "--spec", work / "chain.toml", "--trajectories", args.trajectories,
              "--steps", args.steps)  # fmt: skip
        print(f"built the {args.parts}-part chain of {args.members} members in {time.perf_counter() - t0:.0f} s",
              file=sys.stderr)  # fmt: skip
    n = 2 * args.parts
    if args.calibrate:
        calibrate(args, work, [int(k) for k in args.calibrate.split(",")])
        return
    commands = {
        "rollout": (["rollout", "chain", "--data", test, "--json"], args.trajectories, args.steps),
        "estimate": (
            ["estimate", "chain", "--states", args.states, "--steps", args.estimate_steps, "--json"],
            args.states,
            args.estimate_steps,
        ),
    }
    print(f"{args.members} members of a {args.parts}-part chain ({n} coordinates), float32")
    for what, (command, count, steps) in commands.items():
        if what == args.skip:
            continue
        item = args.members * (steps + 1) * n * 4  # bytes of one trajectory's member states, float32
        print(f"\n`phctl {what}`: {count} trajectories x {steps} steps; the members' states of one trajectory "
              f"take {item / 2**20:.1f} MiB in float32, of all {count * item / 2**30:.2f} GiB")  # fmt: skip
        print("| --max-memory | chunks x trajectories | peak RSS GiB | wall s | largest relative difference |")
        print("| --- | --- | ---: | ---: | ---: |")
        reference, points = None, []
        for bound in args.bounds.split(","):
            flag = [] if bound == "none" else ["--max-memory", bound]  # none: a phctl before the flag
            peak, wall, out, err = measured(env, *command, *flag)
            figures = json.loads(out.strip().splitlines()[-1])
            found = CHUNKS.search(err)
            chunks, size = (int(found.group(1)), int(found.group(2))) if found else (1, count)
            reference = reference or figures
            diff = farthest(figures, reference)
            points.append((size, peak))
            print(f"| {bound} | {chunks} x {size} | {peak:.2f} | {wall:.1f} | {diff:.1e} |")
        points.sort()
        if len(points) > 1 and points[-1][0] > points[0][0]:
            (k0, p0), (k1, p1) = points[0], points[-1]
            slope = (p1 - p0) * 2**30 / ((k1 - k0) * item / (4 * args.members))
            print(f"growth of the peak with the chunk: {slope:.0f} bytes per trajectory and state coordinate "
                  f"({p0:.2f} GiB at {k0}, {p1:.2f} GiB at {k1} trajectories a chunk; the smaller chunk's "
                  "peak may be the compiler's)")  # fmt: skip
    print(f"\nload average {os.getloadavg()[0]:.1f} at the end; {os.cpu_count()} CPUs")


if __name__ == "__main__":
    main()

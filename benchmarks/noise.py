"""Noisy and unevenly sampled measurements: what multi-step training buys (issue 13).

On the paper's setup (submodel 1: m=1, k=1.2, b=1.7 unforced; submodel 2: k=1.5, sine
force; 100 x 500 training transitions each at dt = 0.01; C fitted from 4 draws of 5
composite trajectories), Gaussian noise of each std is added to every training and fitting
dataset (``phctl simulate --noise``); test data are clean. For each horizon, both
submodels are trained with ``phctl train --horizon K``, and C is fitted with
``phctl fit-coupling`` from 4 transitions and from 4 windows of ``--fit-horizon`` steps.
Reported: each submodel's test one-step error against the identity predictor's, the
composite's on clean composite test data (C of the windows), and the largest entry error
of each fitted C.

Jittered sampling: submodel 1 simulated by scipy (solve_ivp, rtol 1e-10) at uniform steps
and at steps varying by +-30% (an HDF5 version-2 file with a ``time`` dataset), both trained
at horizon 1 and tested on the same clean uniform test data.

    python benchmarks/noise.py [--stds 0,0.003,0.01] [--horizons 1,8] [--steps 20000] [--fit-horizon 64]
        [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np
from timing import PHCTL, process_env

S1 = "spring-mass-damper:m=1,k=1.2,b=1.7"
S2 = "spring-mass-damper:m=1,k=1.5,b=1.7"
TRUE_C = np.array([[0, 0, 0, 0], [0, 0, 1, 0], [0, -1, 0, 0], [0, 0, 0, 0]], float)  # phctl chain-coupling 2


def phctl(*args, cwd: Path) -> str:
    done = subprocess.run(
        [*PHCTL, *map(str, args)], cwd=cwd, env=process_env(), capture_output=True, text=True, check=False
    )
    if done.returncode:
        raise SystemExit(f"phctl {' '.join(map(str, args))} failed:\n{done.stderr}")
    return done.stdout


def show(ref: str, cwd: Path) -> dict:
    shown = json.loads(phctl("store", "show", ref, "--store", "store", cwd=cwd))
    return shown.get("provenance", shown)


def ratio(provenance: dict) -> float:
    losses = provenance["losses"]
    return losses["test_one_step_error"] / losses["test_identity_one_step_error"]


def train(data: str, test: str, horizon: int, steps: int, cwd: Path) -> tuple[str, float, float]:
    start = time.perf_counter()
    out = phctl(
        "train",
        "--data",
        data,
        "--test",
        test,
        "--steps",
        steps,
        "--horizon",
        horizon,
        "--store",
        "store",
        "-q",
        cwd=cwd,
    )
    digest = out.strip().splitlines()[-1]
    return digest, ratio(show(digest, cwd)), time.perf_counter() - start


def composite(out: str, trajectories: int, seed: int, *extra, cwd: Path) -> None:
    """The paper's composite (C.npy in ``cwd``), a sine force on subsystem 2."""
    args = f"simulate {out} --coupling C.npy --trajectories {trajectories} --control sine --control-on 2 --seed {seed}"
    phctl(*args.split(), "-s", S1, "-s", S2, *extra, cwd=cwd)


def simulate(cwd: Path, std: float) -> None:
    noise = ("--noise", std) if std > 0 else ()
    phctl("simulate", "s1.h5", "-s", S1, "--trajectories", 100, "--seed", 1, *noise, cwd=cwd)
    phctl("simulate", "s2.h5", "-s", S2, "--trajectories", 100, "--control", "sine", "--seed", 3, *noise, cwd=cwd)
    composite("c_fit.h5", 5, 5, *noise, cwd=cwd)


def scipy_oscillator(path: Path, *, jitter: float, seed: int, n_traj: int = 100, steps: int = 500) -> None:
    """Submodel 1's true system sampled by scipy at steps of 0.01 (1 +- jitter)."""
    import h5py
    from scipy.integrate import solve_ivp

    def field(t, x):  # the paper's spring-mass-damper: H = p^2/2m + k dq^2/2, damping force b qdot^3 (m = 1)
        dq, p = x
        return [p, -1.2 * dq - 1.7 * p**3]

    rng = np.random.default_rng(seed)
    time_ = np.zeros((n_traj, steps + 1))
    states = np.zeros((n_traj, steps + 1, 2))
    for i in range(n_traj):
        dts = 0.01 * (1 + jitter * rng.uniform(-1, 1, steps))
        t = np.concatenate([[0.0], np.cumsum(dts)])
        sol = solve_ivp(field, (0, t[-1]), rng.uniform(-1, 1, 2), t_eval=t, rtol=1e-10, atol=1e-12, method="DOP853")
        time_[i], states[i] = t, sol.y.T
    with h5py.File(path, "w") as f:
        f.create_dataset("states", data=states)
        f.create_dataset("controls", data=np.zeros((n_traj, steps, 1)))  # the part's force, never applied
        if jitter:
            f.create_dataset("time", data=time_)
        else:
            f.attrs["dt"] = 0.01


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--stds", default="0,0.003,0.01")
    ap.add_argument("--horizons", default="1,8")
    ap.add_argument("--steps", type=int, default=20_000)
    ap.add_argument("--fit-horizon", type=int, default=64, help="fit-coupling --horizon beside the one-step fit")
    ap.add_argument("--no-jitter", action="store_true")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    stds = [float(s) for s in args.stds.split(",") if s.strip()]  # --stds '': the jitter comparison alone
    horizons = [int(h) for h in args.horizons.split(",")]
    rows, start = [], time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        base = Path(tmp)
        phctl("chain-coupling", 2, "C.npy", cwd=base)
        assert np.array_equal(np.load(base / "C.npy"), TRUE_C)
        phctl("simulate", "s1_test.h5", "-s", S1, "--trajectories", 20, "--seed", 2, cwd=base)
        phctl("simulate", "s2_test.h5", "-s", S2, "--trajectories", 20, "--control", "sine", "--seed", 4, cwd=base)
        composite("c_test.h5", 20, 6, cwd=base)
        for std in stds:
            simulate(base, std)
            for horizon in horizons:
                sub1, e1, t1 = train("s1.h5", "s1_test.h5", horizon, args.steps, base)
                sub2, e2, t2 = train("s2.h5", "s2_test.h5", horizon, args.steps, base)
                c_errors = {}
                for k in (1, args.fit_horizon):
                    fit = f"fit-coupling {sub1} {sub2} --data c_fit.h5 --horizon {k} --out fit.npy --name fit{k}"
                    phctl(*fit.split(), "--store", "store", "-q", cwd=base)
                    c_errors[k] = float(np.max(np.abs(np.load(base / "fit.npy") - TRUE_C)))
                roll = f"rollout fit{args.fit_horizon} --data c_test.h5 --json --store store"
                metrics = json.loads(phctl(*roll.split(), cwd=base))
                row = {
                    "std": std,
                    "horizon": horizon,
                    "sub1": e1,
                    "sub2": e2,
                    "composite": metrics["one_step_error"] / metrics["identity_one_step_error"],
                    "rollout": metrics["rollout_error"] / metrics["mean_state_norm"],
                    "C_error_one_step": c_errors[1],
                    "C_error": c_errors[args.fit_horizon],
                    "train_seconds": t1 + t2,
                }
                rows.append(row)
                print(json.dumps(row), flush=True)
        jitter = {}
        if not args.no_jitter:
            for name, amount in (("uniform", 0.0), ("jittered", 0.3)):
                scipy_oscillator(base / f"{name}.h5", jitter=amount, seed=11)
                _, error, _ = train(f"{name}.h5", "s1_test.h5", 1, args.steps, base)
                jitter[name] = error
            jitter["ratio"] = jitter["jittered"] / jitter["uniform"]
            print(json.dumps({"jitter": jitter}), flush=True)
    command = f"--stds {args.stds} --horizons {args.horizons} --steps {args.steps} --fit-horizon {args.fit_horizon}"
    print(f"\n`python benchmarks/noise.py {command}` ({time.perf_counter() - start:.0f} s)\n")
    k = args.fit_horizon
    print(
        "| noise std | train --horizon | submodel 1 one-step / identity | submodel 2 | composite, C fitted "
        f"with K = {k} | its rollout / state norm | max abs error of C, K = 1 | K = {k} |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for r in rows:
        print(
            f"| {r['std']:g} | {r['horizon']} | {r['sub1']:.2%} | {r['sub2']:.2%} | {r['composite']:.2%} | "
            f"{r['rollout']:.2%} | {r['C_error_one_step']:.1e} | {r['C_error']:.1e} |"
        )
    if jitter:
        print(
            f"\nJittered sampling (+-30%): submodel 1 test error / identity {jitter['jittered']:.2%} against "
            f"{jitter['uniform']:.2%} uniform (ratio {jitter['ratio']:.2f})"
        )
    if args.json is not None:
        args.json.write_text(json.dumps({"rows": rows, "jitter": jitter}, indent=1))


if __name__ == "__main__":
    main()

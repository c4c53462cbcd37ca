"""Control of composites built from separately learned parts, against the same controller
through the true plant (``--oracle``).

(a) The DC motor, known shaft and pendulum of examples/parts: motor and pendulum learned from
    their own data (``--structure-of``), the shaft known, the shaft-to-arm gain fitted from 4
    transitions. MPC through the motor voltage (|u| <= 10 V) drives the arm from rest to
    theta = 1 rad and holds it. Closed-loop cost against the oracle's, the final |theta - 1|,
    and the compute per control step against the 50 ms sample period.
(b) The paper's ten-part chain (nine of subsystem 1, then subsystem 2, learned from
    sample_data/, composed with the known C), driven at the last mass: bring every mass to rest
    from 4 random states, sampled every 50 ms. The time until the true plant's energy falls
    below 1% of its start, with no control, damping injection u = -K y through the learned
    composite (K = 0.5, 1, 2) and through the plant (K = 1), and MPC through the composite and
    through the plant (horizon 3 s); and the closed-loop cost over the first 30 s.
(c) (a) again with both parts trained on data with noise std 0.01, with ``--horizon 16``, and the
    gain fitted from 4 windows of 64 steps.

    python benchmarks/control.py [--steps 20000] [--json OUT.json]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
S1 = "spring-mass-damper:m=1,k=1.2,b=1.7"
S2 = "spring-mass-damper:m=1,k=1.5,b=1.7"
MOTOR = "dc-motor:L=0.5,R=1,K=0.8,J=0.1,b=0.05"
ARM = "pendulum:m=0.3,l=0.5,b=0.02"
ARM_TASK = ("--target", "arm.theta=1", "--target", "arm.p=0", "--target", "motor.p=0", "--drive", "motor.voltage",
            "--u-max", "10", "--x0", "0,0,0,0,0", "--dt", "0.05", "--steps", "100", "--horizon", "20",
            "--iterations", "10")  # fmt: skip
CHAIN_RUN = 2400  # samples of 0.05 s (120 s) without control and with damping injection
MPC_RUN = 600  # MPC's run (30 s): it is slower per sample, and brings the chain to rest sooner


def phctl(*args, env) -> str:
    p = subprocess.run([sys.executable, "-m", "phctl", *map(str, args)], env=env, capture_output=True, text=True)
    if p.returncode != 0:
        raise SystemExit(f"phctl {' '.join(map(str, args))} failed ({p.returncode}): {p.stderr.strip()}")
    return p.stdout


def motor_arm(work: Path, env, steps: int, noise: float) -> dict:
    """Train the motor and the arm, fit the gain, control the arm through the learned composite and the plant."""
    tag = "noisy" if noise else "clean"
    train_extra = ("--horizon", "16") if noise else ()
    fit_extra = ("--horizon", "64") if noise else ()
    for name, spec, seed in (("motor", MOTOR, 31), ("arm", ARM, 32)):
        data = work / f"{tag}_{name}.h5"
        phctl("simulate", data, "-s", spec, "--control", "sine", "--seed", seed, "--noise", noise, env=env)
        phctl("train", "--data", data, "--structure-of", spec, "--steps", steps, "--name", f"{tag}_{name}", "-q",
              *train_extra, env=env)  # fmt: skip
    text = (ROOT / "examples" / "parts" / "motor_arm.toml").read_text()
    text = text.replace('model = "motor1"', f'model = "{tag}_motor"').replace('model = "arm1"', f'model = "{tag}_arm"')
    (work / "motor_arm.toml").write_text((ROOT / "examples" / "parts" / "motor_arm.toml").read_text())
    head, sep, _ = text.rpartition("gain = ")
    (work / f"{tag}_fit.toml").write_text(head + sep + '"fit"\n')
    system_data = work / f"{tag}_system.h5"
    phctl("simulate", system_data, "--spec", work / "motor_arm.toml", "--trajectories", "5", "--control", "sine",
          "--control-on", "1", "--seed", "50", "--noise", noise, env=env)  # fmt: skip
    phctl("fit-coupling", "--spec", work / f"{tag}_fit.toml", "--data", system_data, "--transitions", "4",
          "--name", f"{tag}_motor_arm", *fit_extra, env=env)  # fmt: skip
    plant = ("--spec", work / "motor_arm.toml")
    learned = json.loads(phctl("control", f"{tag}_motor_arm", *plant, *ARM_TASK, "--json", env=env))
    oracle = json.loads(phctl("control", "--oracle", *plant, *ARM_TASK, "--json", env=env))
    row = {
        "case": f"motor_arm ({tag})",
        "cost": learned["cost"],
        "oracle_cost": oracle["cost"],
        "cost_ratio": learned["cost"] / oracle["cost"],
        "final_error": learned["final_error"],
        "oracle_final_error": oracle["final_error"],
        "step_seconds": learned["step_seconds"],
        "oracle_step_seconds": oracle["step_seconds"],
        "bound_violations": learned["bound_violations"],
        "dt": learned["dt"],
    }
    print(f"  {json.dumps(row)}", file=sys.stderr, flush=True)
    return row


def closed_loop_figures(path: Path, plant) -> tuple[float, float]:
    """(median over trajectories of the first time the plant's energy is below 1% of its start,
    the mean closed-loop cost over the first MPC_RUN samples, Q = I and r = 1e-3 as the task's)."""
    import h5py

    from phctl.control import energies

    with h5py.File(path) as f:
        states, inputs, dt = f["states"][()], f["controls"][()], float(f.attrs["dt"])
    h = energies(plant, states)
    below = h < 0.01 * h[:, :1]
    first = [np.argmax(row) * dt if row.any() else np.inf for row in below]
    cost = np.sum(states[:, 1 : MPC_RUN + 1] ** 2) + 1e-3 * np.sum(inputs[:, :MPC_RUN] ** 2)
    return float(np.median(first)), float(cost / len(states))


def chain(work: Path, env, steps: int) -> dict:
    import jax

    from phctl.systems import Composite, chain_coupling, parse_subsystem

    sd = ROOT / "sample_data"
    phctl("train", "--data", sd / "smd1_train.h5", "--steps", steps, "--name", "sub1", "-q", env=env)
    phctl("train", "--data", sd / "smd2_train.h5", "--steps", steps, "--name", "sub2", "-q", env=env)
    # (the chain's damping is cubic: without control its energy decays slowly at small amplitude)
    phctl("chain-coupling", "10", work / "C10.npy", env=env)
    phctl("compose", *(["sub1"] * 9), "sub2", "--coupling", work / "C10.npy", "--name", "chain10", env=env)
    specs = [a for s in [S1] * 9 + [S2] for a in ("-s", s)]
    plant_args = (*specs, "--coupling", work / "C10.npy")
    task = ("--target", "*=0", "--drive", "9", "--trajectories", "4", "--seed", "1", "--dt", "0.05", "--json")
    with jax.enable_x64(True):
        plant = Composite([parse_subsystem(s) for s in [S1] * 9 + [S2]], chain_coupling(10))
    out: dict = {"case": "chain10 to rest"}
    damped = ("--controller", "damping", "--steps", CHAIN_RUN)
    runs = {
        "none": ("chain10", *damped, "--gain", "0"),
        "damping_K0.5": ("chain10", *damped, "--gain", "0.5"),
        "damping_K1": ("chain10", *damped, "--gain", "1"),
        "damping_K2": ("chain10", *damped, "--gain", "2"),
        "damping_oracle_K1": ("--oracle", *damped, "--gain", "1"),
        "mpc": ("chain10", "--horizon", "60", "--steps", MPC_RUN),
        "mpc_oracle": ("--oracle", "--horizon", "60", "--steps", MPC_RUN),
    }
    for label, args in runs.items():
        path = work / f"chain_{label}.h5"
        start = time.perf_counter()
        metrics = json.loads(phctl("control", *args, *plant_args, *task, "--out", path, env=env))
        with jax.enable_x64(True):
            out[f"{label}_time_to_1pct"], out[f"{label}_cost_first_30s"] = closed_loop_figures(path, plant)
        out[f"{label}_step_seconds"] = metrics["step_seconds"]
        out[f"{label}_wall_s"] = time.perf_counter() - start
        print(f"  {label}: {out[f'{label}_time_to_1pct']:.2f} s to 1% energy", file=sys.stderr, flush=True)
    best = min(("damping_K0.5", "damping_K1", "damping_K2"), key=lambda k: out[f"{k}_time_to_1pct"])
    out["best_damping"] = best
    out["damping_speedup"] = out["none_time_to_1pct"] / out[f"{best}_time_to_1pct"]
    out["mpc_over_damping"] = out["mpc_time_to_1pct"] / out[f"{best}_time_to_1pct"]
    out["mpc_cost_over_damping"] = out["mpc_cost_first_30s"] / out[f"{best}_cost_first_30s"]
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--steps", type=int, default=20_000)
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--cases", default="a,b,c", help="Which of (a), (b), (c) to run.")
    args = ap.parse_args()
    cases = set(args.cases.split(","))
    start = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        env = {**os.environ, "PHCTL_STORE": str(work / "store")}
        result: dict = {}
        if "a" in cases:
            print("(a) motor, shaft and arm", file=sys.stderr, flush=True)
            result["a"] = motor_arm(work, env, args.steps, 0.0)
        if "b" in cases:
            print("(b) the ten-part chain", file=sys.stderr, flush=True)
            result["b"] = chain(work, env, args.steps)
        if "c" in cases:
            print("(c) motor, shaft and arm from noisy data", file=sys.stderr, flush=True)
            result["c"] = motor_arm(work, env, args.steps, 0.01)
    result["seconds"] = time.perf_counter() - start
    print(json.dumps(result, indent=1))
    if args.json is not None:
        args.json.write_text(json.dumps(result, indent=1) + "\n")


if __name__ == "__main__":
    main()

"""Noisy measurements beyond the paper's pair: a DC motor driving a pendulum through a known shaft.

The system is ``examples/parts/motor_arm.toml`` with the shaft-to-arm gain (true value -1)
unknown. The motor and the arm are each simulated alone under sine inputs (``phctl
simulate``, 100 x 500 steps at dt = 0.01) with Gaussian noise of each std on every state,
and trained with ``phctl train --structure-of SPEC --horizon K``; their test sets are clean.
The gain is fitted with ``phctl fit-coupling --spec`` from 4 transitions and from 4 windows
of ``--fit-horizon`` steps of 5 noisy composite trajectories, everything else held. Reported:
each part's test one-step error against the identity predictor's; the composite with the
windows' gain on 20 clean composite trajectories (one-step error against the identity
predictor's, rollout error against the state norm); each fitted gain's relative error.

    python benchmarks/noise_parts.py [--stds 0,0.01] [--horizons 1,16] [--steps 20000] [--fit-horizon 64]
        [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from noise import phctl, ratio, show

ROOT = Path(__file__).resolve().parent.parent
SYSTEM = ROOT / "examples" / "parts" / "motor_arm.toml"
PARTS = {"motor": "dc-motor:L=0.5,R=1,K=0.8,J=0.1,b=0.05", "arm": "pendulum:m=0.3,l=0.5,b=0.02"}
TRUE_GAIN = -1.0  # the last connection of motor_arm.toml: C[shaft.dq, arm.p]


def fit_file(out: Path, models: dict[str, str]) -> None:
    """motor_arm.toml with the trained models named and its last gain unknown."""
    text = SYSTEM.read_text().replace('model = "motor1"', f'model = "{models["motor"]}"')
    text = text.replace('model = "arm1"', f'model = "{models["arm"]}"')
    head, sep, _ = text.rpartition("gain = ")
    out.write_text(head + sep + '"fit"\n')


def main() -> None:
    ap = argparse.ArgumentParser(description=(__doc__ or "").split("\n")[0])
    ap.add_argument("--stds", default="0,0.01")
    ap.add_argument("--horizons", default="1,16")
    ap.add_argument("--steps", type=int, default=20_000)
    ap.add_argument("--fit-horizon", type=int, default=64)
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args()
    stds = [float(s) for s in args.stds.split(",")]
    horizons = [int(h) for h in args.horizons.split(",")]
    k = args.fit_horizon
    rows, start = [], time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        base = Path(tmp)
        for seed, (name, spec) in enumerate(PARTS.items()):
            phctl("simulate", f"{name}_test.h5", "-s", spec, "--trajectories", 20, "--control", "sine",
                  "--seed", 10 + seed, cwd=base)  # fmt: skip
        common = ("--spec", SYSTEM, "--control", "sine", "--control-on", 1)
        phctl("simulate", "c_test.h5", *common, "--trajectories", 20, "--seed", 20, cwd=base)
        for j, std in enumerate(stds):
            noise = ("--noise", std) if std > 0 else ()
            for seed, (name, spec) in enumerate(PARTS.items()):
                phctl("simulate", f"{name}.h5", "-s", spec, "--control", "sine", "--seed", seed, *noise, cwd=base)
            phctl("simulate", "c_fit.h5", *common, "--trajectories", 5, "--seed", 21, *noise, cwd=base)
            for horizon in horizons:
                models, errors, seconds = {}, {}, 0.0
                for name, spec in PARTS.items():
                    t0 = time.perf_counter()
                    out = phctl("train", "--data", f"{name}.h5", "--test", f"{name}_test.h5", "--structure-of", spec,
                                "--steps", args.steps, "--horizon", horizon, "--store", "store", "-q", cwd=base)  # fmt: skip
                    seconds += time.perf_counter() - t0
                    models[name] = out.strip().splitlines()[-1]
                    errors[name] = ratio(show(models[name], base))
                fit_file(base / "fit.toml", models)
                gains = {}
                for window in (1, k):
                    label = f"fit{j}_{horizon}_{window}"
                    phctl("fit-coupling", "--spec", "fit.toml", "--data", "c_fit.h5", "--transitions", 4,
                          "--horizon", window, "--name", label, "--store", "store", "-q", cwd=base)  # fmt: skip
                    (gains[window],) = show(label, base)["fitted_gains"].values()
                roll = f"rollout fit{j}_{horizon}_{k} --data c_test.h5 --json --store store"
                metrics = json.loads(phctl(*roll.split(), cwd=base).strip().splitlines()[-1])
                row = {
                    "std": std,
                    "horizon": horizon,
                    "motor": errors["motor"],
                    "arm": errors["arm"],
                    "composite": metrics["one_step_error"] / metrics["identity_one_step_error"],
                    "rollout": metrics["rollout_error"] / metrics["mean_state_norm"],
                    "gain_error_one_step": abs(gains[1] - TRUE_GAIN) / abs(TRUE_GAIN),
                    "gain_error": abs(gains[k] - TRUE_GAIN) / abs(TRUE_GAIN),
                    "train_seconds": seconds,
                }
                rows.append(row)
                print(json.dumps(row), flush=True)
    command = f"--stds {args.stds} --horizons {args.horizons} --steps {args.steps} --fit-horizon {k}"
    print(f"\n`python benchmarks/noise_parts.py {command}` ({time.perf_counter() - start:.0f} s)\n")
    print(
        "| noise std | train --horizon | motor one-step / identity | arm | composite, gain from "
        f"K = {k} | its rollout / state norm | gain error, 4 transitions | K = {k} | training s |"
    )
    print("| --- | --- | --- | --- | --- | --- | --- | --- | --- |")
    for r in rows:
        print(
            f"| {r['std']:g} | {r['horizon']} | {r['motor']:.2%} | {r['arm']:.2%} | {r['composite']:.2%} | "
            f"{r['rollout']:.2%} | {r['gain_error_one_step']:.1%} | {r['gain_error']:.1%} | {r['train_seconds']:.0f} |"
        )
    if args.json is not None:
        args.json.write_text(json.dumps(rows, indent=1))


if __name__ == "__main__":
    main()

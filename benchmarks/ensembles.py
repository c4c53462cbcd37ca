"""Ensembles of parts: is the mean better than a member, is the band calibrated, what does it cost?

Three systems, every part trained from its own data alone as a 10-member ensemble
(``phctl train --seeds 0-9 --test HELD_OUT.h5``, which calibrates the band on the held-out
data), composed, and rolled out on composite data no part saw:

- ``pair``, ``chain10``: the paper's two spring-mass-dampers (sample_data/), the pair and the
  ten-subsystem chain (nine of subsystem 1, then subsystem 2, the last one driven), known C;
- ``motor_arm``: the DC motor, known shaft and pendulum of examples/parts, the last gain
  fitted from 4 transitions per member (``fit-coupling --spec``);
- ``scipy_pair``: a Duffing part (linear damping) and a cosh part (cubic damping), simulated
  by scipy (tests/helpers/reference_systems.py), joined as in the paper, known C.

For each: the ensemble mean's rollout error against the median member's, both against the mean
state norm; how much of their rollout error the members share (``shared_error_share``); the band's coverage before and after calibration; ``phctl estimate``'s one-step
and rollout errors against the measured ones. Then the whole-process time of
``phctl rollout`` of the 10-member chain against one of its members (compilation cache off,
median of 3, in one run).

    python benchmarks/ensembles.py [--steps 20000] [--members 10] [--bootstrap] [--systems paper,motor_arm,scipy]
        [--json OUT.json]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
S1 = "spring-mass-damper:m=1,k=1.2,b=1.7"
S2 = "spring-mass-damper:m=1,k=1.5,b=1.7"
MOTOR = "dc-motor:L=0.5,R=1,K=0.8,J=0.1,b=0.05"
ARM = "pendulum:m=0.3,l=0.5,b=0.02"


def phctl(*args, env, capture=True) -> str:
    p = subprocess.run(
        [sys.executable, "-m", "phctl", *map(str, args)], env=env, capture_output=capture, text=True, check=False
    )
    if p.returncode != 0:
        raise SystemExit(f"phctl {' '.join(map(str, args))} failed ({p.returncode}): {p.stderr.strip()}")
    return p.stdout


def timed(*args, env) -> float:
    start = time.perf_counter()
    phctl(*args, env=env)
    return time.perf_counter() - start


def scipy_parts(work: Path) -> dict:
    from helpers.reference_systems import PAIR_COUPLING, Part, dataset, pair_field, write_h5

    parts = (Part("duffing", "linear", m=1.0, k=1.0, a=2.0, b=0.5), Part("cosh", "cubic", m=0.8, k=1.5, b=0.8))
    files = {}
    for i, p in enumerate(parts):
        files[f"train{i}"] = write_h5(work / f"sp{i}.h5", *dataset(p.field, 2, 1, 100, 500, 0.01, 11 + i, [0]), 0.01)
        files[f"test{i}"] = write_h5(work / f"sp{i}_test.h5", *dataset(p.field, 2, 1, 20, 500, 0.01, 21 + i, [0]), 0.01)
    comp = dataset(lambda x, u: pair_field(parts, x, u), 4, 2, 20, 500, 0.01, 13, [1])
    files["comp"] = write_h5(work / "sp_comp.h5", *comp, 0.01)
    np.save(work / "sp_C.npy", PAIR_COUPLING)
    files["C"] = work / "sp_C.npy"
    return files


def summarise(name: str, rollout: dict, estimate: dict | None) -> dict:
    row = {
        "system": name,
        "mean_rollout": rollout["rollout_error"] / rollout["mean_state_norm"],
        "median_member_rollout": rollout["median_member_rollout_error"] / rollout["mean_state_norm"],
        "one_step_ratio": rollout["one_step_error"] / rollout["identity_one_step_error"],
        "coverage_raw": rollout.get("coverage_90_uncalibrated", rollout["coverage_90"]),
        "coverage": rollout["coverage_90"],
        "one_step_error": rollout["one_step_error"],
        "rollout_error": rollout["rollout_error"],
    }
    row["mean_over_median"] = row["mean_rollout"] / row["median_member_rollout"]
    each = sorted(m["rollout_error"] / rollout["mean_state_norm"] for m in rollout["members"])
    row["best_member_rollout"], row["worst_member_rollout"] = each[0], each[-1]
    if estimate is not None:
        row["estimated_one_step"] = estimate["one_step_error"]
        row["estimated_rollout"] = estimate["rollout_error"]
        row["one_step_estimate_ratio"] = estimate["one_step_error"] / rollout["one_step_error"]
        row["rollout_estimate_ratio"] = estimate["rollout_error"] / rollout["rollout_error"]
    return row


def shared_error_share(predicted: Path, data: Path) -> float:
    """How much of the members' rollout error they share: sum ||mean_i e_i||^2 over
    mean_i sum ||e_i||^2, e_i member i's error at every coordinate and time t >= 1. With errors
    that are a common part plus independent ones of equal size, it is the common part's share
    of each member's squared error, and the ensemble mean's RMS error is sqrt(share) of the
    members' RMS error at best (1/M of the rest is left with M members)."""
    import h5py

    with h5py.File(predicted, "r") as f, h5py.File(data, "r") as g:
        members = np.asarray(f["member_states"], np.float64)[:, :, 1:]
        true = np.asarray(g["states"], np.float64)[:, 1:]
    errors = members - true[None]
    return float(np.sum(errors.mean(axis=0) ** 2) / np.mean(np.sum(errors**2, axis=(1, 2, 3))))


def rollout_and_estimate(name: str, model: str, data: Path, env, steps: int) -> dict:
    predicted = Path(env["PHCTL_STORE"]).parent / f"{name.split()[0]}_members.h5"
    rolled = json.loads(phctl("rollout", model, "--data", data, "--json", "--out", predicted, "--members", env=env))
    try:
        estimated = json.loads(phctl("estimate", model, "--steps", steps, "--json", env=env))
    except SystemExit as e:  # an older phctl without the command
        print(f"  estimate: {e}", file=sys.stderr)
        estimated = None
    row = summarise(name, rolled, estimated)
    row["shared_error_share"] = shared_error_share(predicted, data)
    print(f"  {name}: {json.dumps(row)}", file=sys.stderr, flush=True)
    return row


def main() -> None:  # noqa: PLR0915 - one benchmark, step by step
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--steps", type=int, default=20_000)
    ap.add_argument("--members", type=int, default=10)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--json", type=Path, default=None)
    ap.add_argument("--bootstrap", action="store_true", help="Train the members with --bootstrap (bagging).")
    ap.add_argument("--systems", default="paper,motor_arm,scipy", help="Which: paper (the pair, the 10-chain and "
                    "the timing), motor_arm, scipy; comma-separated.")  # fmt: skip
    args = ap.parse_args()
    systems = set(args.systems.split(","))
    seeds = f"0-{args.members - 1}"
    rows = []
    start = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        env = {**os.environ, "PHCTL_STORE": str(work / "store"), "PHCTL_COMPILATION_CACHE": "off"}
        train = ("--steps", args.steps, "--seeds", seeds, "-q", *(("--bootstrap",) if args.bootstrap else ()))

        if "paper" in systems:
            rows += paper_systems(work, train, env)
        if "motor_arm" in systems:
            rows.append(motor_arm(work, train, env))
        if "scipy" in systems:
            rows.append(scipy_pair(work, train, env))
        timing = chain_timing(work, args.repeats, env) if "paper" in systems else None
    result = {"steps": args.steps, "members": args.members, "bootstrap": args.bootstrap, "rows": rows, "timing": timing,
              "seconds": time.perf_counter() - start}  # fmt: skip
    print(json.dumps(result, indent=1))
    if args.json is not None:
        args.json.write_text(json.dumps(result, indent=1) + "\n")
    print(_table(rows, timing), file=sys.stderr)


def paper_systems(work: Path, train: tuple, env) -> list[dict]:
    """The paper's pair and 10-chain, with known C."""
    sd = ROOT / "sample_data"
    print("paper's parts", file=sys.stderr, flush=True)
    phctl("train", "--data", sd / "smd1_train.h5", "--test", sd / "smd1_test.h5", "--name", "sub1", *train, env=env)
    phctl("train", "--data", sd / "smd2_train.h5", "--test", sd / "smd2_test.h5", "--name", "sub2", *train, env=env)
    phctl("compose", "sub1", "sub2", "--coupling", sd / "coupling.npy", "--name", "pair", env=env)
    rows = [rollout_and_estimate("pair", "pair", sd / "composite_test.h5", env, 500)]
    phctl("chain-coupling", "10", work / "C10.npy", env=env)
    specs = [a for s in [S1] * 9 + [S2] for a in ("-s", s)]
    phctl("simulate", work / "chain10.h5", *specs, "--coupling", work / "C10.npy", "--trajectories", "20",
          "--control", "sine", "--control-on", "10", "--seed", "7", env=env)  # fmt: skip
    phctl("compose", *(["sub1"] * 9), "sub2", "--coupling", work / "C10.npy", "--name", "chain10", env=env)
    rows.append(rollout_and_estimate("chain10", "chain10", work / "chain10.h5", env, 500))
    return rows


def motor_arm(work: Path, train: tuple, env) -> dict:
    """The motor, known shaft and pendulum of examples/parts, the gain fitted per member."""
    print("motor, shaft, pendulum", file=sys.stderr, flush=True)
    for name, spec, seed in (("motor", MOTOR, 31), ("arm", ARM, 32)):
        phctl("simulate", work / f"{name}.h5", "-s", spec, "--control", "sine", "--seed", seed, env=env)
        phctl("simulate", work / f"{name}_test.h5", "-s", spec, "--control", "sine", "--trajectories", "20",
              "--seed", seed + 10, env=env)  # fmt: skip
        phctl("train", "--data", work / f"{name}.h5", "--test", work / f"{name}_test.h5", "--structure-of", spec,
              "--name", name, *train, env=env)  # fmt: skip
    text = (ROOT / "examples" / "parts" / "motor_arm.toml").read_text()
    text = text.replace('model = "motor1"', 'model = "motor"').replace('model = "arm1"', 'model = "arm"')
    (work / "motor_arm.toml").write_text(text)
    head, sep, _ = text.rpartition("gain = ")
    (work / "motor_arm_fit.toml").write_text(head + sep + '"fit"\n')
    system_data = work / "motor_arm.h5"
    phctl("simulate", system_data, "--spec", work / "motor_arm.toml", "--trajectories", "20", "--control", "sine",
          "--control-on", "1", "--seed", "50", env=env)  # fmt: skip
    phctl("fit-coupling", "--spec", work / "motor_arm_fit.toml", "--data", system_data, "--transitions", "4",
          "--name", "motor_arm", env=env)  # fmt: skip
    return rollout_and_estimate("motor_arm (gain fitted)", "motor_arm", system_data, env, 500)


def scipy_pair(work: Path, train: tuple, env) -> dict:
    """A Duffing part and a cosh part simulated by scipy, known C."""
    print("scipy's Duffing and cosh parts", file=sys.stderr, flush=True)
    files = scipy_parts(work)
    for i in (0, 1):
        phctl("train", "--data", files[f"train{i}"], "--test", files[f"test{i}"], "--name", f"sp{i}", *train, env=env)
    phctl("compose", "sp0", "sp1", "--coupling", files["C"], "--name", "scipy_pair", env=env)
    return rollout_and_estimate("scipy_pair", "scipy_pair", files["comp"], env, 500)


def chain_timing(work: Path, repeats: int, env) -> dict:
    """Whole-process rollout of the 10-member chain against one of its members, interleaved."""
    print("timing: the 10-member chain against one member", file=sys.stderr, flush=True)
    member = json.loads(phctl("store", "show", "chain10", env=env))["members"][0]
    one, ten = [], []
    for _ in range(repeats):  # interleaved, so that drift in the machine hits both alike
        one.append(timed("rollout", member, "--data", work / "chain10.h5", "--json", env=env))
        ten.append(timed("rollout", "chain10", "--data", work / "chain10.h5", "--json", env=env))
    return {
        "one_member_s": statistics.median(one),
        "ensemble_s": statistics.median(ten),
        "ratio": statistics.median(ten) / statistics.median(one),
    }


def _table(rows: list[dict], timing: dict | None) -> str:
    lines = [
        "| system | mean rollout / state norm | members' (best, median, worst) | mean / median | coverage raw "
        "| calibrated | estimate / measured one-step | estimate / measured rollout | shared error share |",
        "| --- | --- | --- | --- | --- | --- | --- | --- | --- |",
    ]
    for r in rows:
        est = (
            (f"{r['one_step_estimate_ratio']:.2f}", f"{r['rollout_estimate_ratio']:.2f}")
            if "one_step_estimate_ratio" in r
            else ("-", "-")
        )
        lines.append(
            f"| {r['system']} | {r['mean_rollout']:.2%} | {r['best_member_rollout']:.2%}, "
            f"{r['median_member_rollout']:.2%}, {r['worst_member_rollout']:.2%} | "
            f"{r['mean_over_median']:.2f} | {r['coverage_raw']:.2f} | {r['coverage']:.2f} | {est[0]} | {est[1]} | "
            f"{r.get('shared_error_share', float('nan')):.2f} |"
        )
    if timing is not None:
        lines.append(
            f"\nrollout of the 10-chain, whole process: one member {timing['one_member_s']:.2f} s, "
            f"the ensemble {timing['ensemble_s']:.2f} s ({timing['ratio']:.2f}x)"
        )
    return "\n".join(lines)


if __name__ == "__main__":
    main()

"""Which rule should give a composite ensemble its band's calibration factors from its parts'?

Builds the four composite ensembles of ``benchmarks/ensembles.py`` (10 members per part, 20,000
steps), rolls every part's ensemble out with ``--members`` on its own held-out data, and scores
rules for the composite's factors on each composite's rollout of its test data: the share of
true states (each coordinate, each time t >= 1) inside the members' 90% band so widened. Each
part's factor per coordinate is phctl's (``phctl.ensemble.calibration_scales``): the 90%
quantile of |true - centre| / half-width on its held-out rollouts.

    python benchmarks/calibration_rules.py [--steps 20000] [--work DIR]

The rules (a known part, the motor and arm's shaft, takes the geometric mean of the learned
parts' factors in each):
- own: each coordinate its own part's factor (phctl before 2026-12-21);
- part max: each part its largest factor;
- part pooled: each part the 90% quantile of its coordinates' ratios pooled;
- all pooled: one factor, the 90% quantile of every part's ratios pooled;
- max all: every coordinate the largest factor of any part;
- coupled: at least the largest factor of a learned part joined to it by C: phctl's rule, read
  from the composite ensemble's stored calibration (``phctl store show``), not computed here.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
from pathlib import Path

import h5py
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import ensembles as E  # noqa: E402 - this directory's benchmark, whose systems these are

from phctl.ensemble import band, calibration_scales  # noqa: E402

LEVEL = 0.9


def systems(work: Path) -> dict:
    """Each composite ensemble (by its store name): its members' rollout (written by
    ensembles.rollout_and_estimate), its data and its parts in order (None: the known shaft)."""
    sd = E.ROOT / "sample_data"
    return {
        "pair": (work / "pair_members.h5", sd / "composite_test.h5", ["sub1", "sub2"]),
        "chain10": (work / "chain10_members.h5", work / "chain10.h5", ["sub1"] * 9 + ["sub2"]),
        "motor_arm": (work / "motor_arm_members.h5", work / "motor_arm.h5", ["motor", None, "arm"]),
        "scipy_pair": (work / "scipy_pair_members.h5", work / "sp_comp.h5", ["sp0", "sp1"]),
    }


def held_out(work: Path) -> dict:
    sd = E.ROOT / "sample_data"
    return {"sub1": sd / "smd1_test.h5", "sub2": sd / "smd2_test.h5", "motor": work / "motor_test.h5",
            "arm": work / "arm_test.h5", "sp0": work / "sp0_test.h5", "sp1": work / "sp1_test.h5"}  # fmt: skip


def rollouts(predicted: Path, data: Path) -> tuple[np.ndarray, np.ndarray]:
    """(members' states [M, N, T+1, n], true states [N, T+1, n])."""
    with h5py.File(predicted, "r") as f, h5py.File(data, "r") as g:
        return np.asarray(f["member_states"], np.float64), np.asarray(g["states"], np.float64)


def ratios(members: np.ndarray, true: np.ndarray) -> np.ndarray:
    """|true - centre| / half-width at t >= 1, [N, T, n] (inf where the band has no width)."""
    centre, half = band(members)
    err, half = np.abs(true - centre)[:, 1:], half[:, 1:]
    return np.where(half > 0, err / np.where(half > 0, half, 1.0), np.inf)


def quantile(z: np.ndarray) -> float:
    return float(np.quantile(z[np.isfinite(z)], LEVEL))


def factors(rule: str, parts: list, own: dict, pooled: dict) -> np.ndarray:
    """The composite's factors by one of the rules computed here (all but "coupled")."""
    learned = [p for p in parts if p is not None]
    every = [v for p in learned for v in own[p]]
    shared = float(np.exp(np.mean(np.log(every))))
    everything = quantile(np.concatenate([pooled[p] for p in dict.fromkeys(learned)]))
    out = []
    for p in parts:
        if p is None:
            out.append([max(every) if rule == "max all" else shared])
        elif rule == "own":
            out.append(own[p])
        elif rule == "part max":
            out.append([max(own[p])] * len(own[p]))
        elif rule == "part pooled":
            out.append([quantile(pooled[p])] * len(own[p]))
        elif rule == "all pooled":
            out.append([everything] * len(own[p]))
        else:  # max all
            out.append([max(every)] * len(own[p]))
    return np.concatenate(out)


RULES = ("own", "part max", "part pooled", "all pooled", "max all", "coupled")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--steps", type=int, default=20_000)
    ap.add_argument(
        "--work", type=Path, default=None, help="Keep the store and rollouts here (default: a temporary one)."
    )
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        work = args.work or Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        env = {**os.environ, "PHCTL_STORE": str(work / "store"), "PHCTL_COMPILATION_CACHE": "off"}
        train = ("--steps", args.steps, "--seeds", "0-9", "-q")
        E.paper_systems(work, train, env)
        E.motor_arm(work, train, env)
        E.scipy_pair(work, train, env)
        own, pooled = {}, {}
        for part, data in held_out(work).items():
            out = work / f"part_{part}.h5"
            E.phctl("rollout", part, "--data", data, "--json", "--out", out, "--members", env=env)
            members, true = rollouts(out, data)
            own[part] = [float(v) for v in calibration_scales(true, members)]
            pooled[part] = ratios(members, true).reshape(-1)
        print("each part's factors on its held-out data:", {p: np.round(v, 2).tolist() for p, v in own.items()})
        print("| rule | " + " | ".join(systems(work)) + " |")
        print("| --- " * (len(systems(work)) + 1) + "|")
        scored = {}
        for name, (predicted, data, parts) in systems(work).items():
            members, true = rollouts(predicted, data)
            z = ratios(members, true)
            rules = {rule: factors(rule, parts, own, pooled) for rule in RULES if rule != "coupled"}
            rules["coupled"] = np.asarray(json.loads(E.phctl("store", "show", name, env=env))["calibration"]["scales"])
            scored[name] = {rule: float((z <= s).mean()) for rule, s in rules.items()}
            for rule in ("own", "coupled"):
                each = (z <= rules[rule]).mean(axis=(0, 1))
                print(f"{name}, {rule}: per coordinate", " ".join(f"{v:.2f}" for v in each))
        for rule in RULES:
            print(f"| {rule} | " + " | ".join(f"{scored[n][rule]:.3f}" for n in scored) + " |")


if __name__ == "__main__":
    main()

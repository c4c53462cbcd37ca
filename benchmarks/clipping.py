"""A position sensor that clips: training with the clipped samples masked against without (issue 38, item 3).

Two plants, integrated by scipy (DOP853, rtol 1e-10), six training trajectories of 120 steps
at dt = 0.1 under u = a sin(w t) (a in [0.5, 1], w in [0.6, 1.4], random initial states in
[-1, 1]^2), written as a long-format CSV whose position column saturates at ``--clip``:

- ``linear``: q' = p, p' = -q - 0.3 p + u;
- ``duffing``: q' = p, p' = -q - q^3 - 0.3 p + u (a hardening spring: not linear).

Each CSV is imported twice, ``phctl import-csv`` without and with ``--clip-above q=CLIP`` (and the
unclipped recordings once: the best a mask can give back), and
trained with ``phctl train --steps STEPS`` at each ``--horizon`` (and ``--no-quadratic`` where
``--no-quadratic`` is given, so that Adam, not the linear start, does the work). Reported: the
share of clipped position samples, and ``phctl rollout --json``'s rollout error on an unclipped
validation record of 200 steps driven by u = 0.8 sin(1.1 t) from (0.3, -0.2), with the mean
state norm for scale.

    python benchmarks/clipping.py [--clip 0.5] [--steps 2000] [--horizons 1,8] [--no-quadratic]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import tempfile
import time
from pathlib import Path

import h5py
import numpy as np
from scipy.integrate import solve_ivp
from timing import PHCTL, process_env

DT = 0.1
PLANTS = {
    "linear": lambda x, u: [x[1], -x[0] - 0.3 * x[1] + u],
    "duffing": lambda x, u: [x[1], -x[0] - x[0] ** 3 - 0.3 * x[1] + u],
}


def simulate(plant: str, x0, amp: float, w: float, steps: int) -> tuple[np.ndarray, np.ndarray]:
    f = PLANTS[plant]
    u = amp * np.sin(w * DT * np.arange(steps))
    xs = [np.asarray(x0, float)]
    for k in range(steps):
        sol = solve_ivp(lambda t, x, uk=u[k]: f(x, uk), (0, DT), xs[-1], method="DOP853", rtol=1e-10, atol=1e-12)
        xs.append(sol.y[:, -1])
    return np.array(xs), u


def phctl(*args) -> str:
    done = subprocess.run([*PHCTL, *map(str, args)], env=process_env(), capture_output=True, text=True, check=False)
    if done.returncode:
        raise SystemExit(f"phctl {' '.join(map(str, args))} failed: {done.stderr.strip()}")
    return done.stdout


def run(plant: str, clip: float, steps: int, horizons: list[int], quadratic: bool, work: Path) -> list[dict]:
    rng = np.random.default_rng(0)
    records = [
        simulate(plant, rng.uniform(-1, 1, 2), rng.uniform(0.5, 1), rng.uniform(0.6, 1.4), 120) for _ in range(6)
    ]
    for tag, limit in (("clipped", clip), ("unclipped", np.inf)):
        lines = ["id,t,q,p,u"]
        for i, (xs, u) in enumerate(records):
            for k, (q, p) in enumerate(xs):
                uk = float(u[k]) if k < len(u) else 0.0
                lines.append(f"{i},{k * DT!r},{float(min(q, limit))!r},{float(p)!r},{uk!r}")
        (work / f"{plant}-{tag}.csv").write_text("\n".join(lines) + "\n")
    share = float(np.mean([np.mean(xs[:, 0] >= clip) for xs, _ in records]))
    xs, u = simulate(plant, [0.3, -0.2], 0.8, 1.1, 200)
    val = work / f"{plant}-val.h5"
    with h5py.File(val, "w") as f:
        f["states"], f["controls"], f.attrs["dt"] = xs[None], u[None, :, None], DT
    rows = []
    for masked in (False, True, None):  # None: the unclipped recordings, the best a mask can give back
        data = work / f"{plant}-{masked}.h5"
        clip_flags = ["--clip-above", f"q={clip}"] if masked else []
        csv = work / f"{plant}-{'unclipped' if masked is None else 'clipped'}.csv"
        phctl(
            "import-csv",
            csv,
            data,
            "--time",
            "t",
            "--states",
            "q,p",
            "--controls",
            "u",
            "--trajectory",
            "id",
            *clip_flags,
        )
        for horizon in horizons:
            name = f"{plant}-{masked}-{horizon}"
            began = time.perf_counter()
            phctl("train", "--data", data, "--steps", steps, "--horizon", horizon, "--name", name,
                  "--store", work / "store", "-q", *([] if quadratic else ["--no-quadratic"]))  # fmt: skip
            seconds = time.perf_counter() - began
            metrics = json.loads(
                phctl("rollout", name, "--data", val, "--json", "--store", work / "store").splitlines()[-1]
            )
            rows.append({"plant": plant, "masked": masked, "horizon": horizon, "clipped_share": share,
                         "rollout_error": metrics["rollout_error"], "mean_state_norm": metrics["mean_state_norm"],
                         "train_seconds": seconds})  # fmt: skip
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--clip", type=float, default=0.5)
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--horizons", default="1,8")
    parser.add_argument("--no-quadratic", action="store_true")
    args = parser.parse_args()
    horizons = [int(h) for h in args.horizons.split(",")]
    print(f"clip {args.clip}, {args.steps} steps, quadratic {not args.no_quadratic}")
    print(
        "| plant | clipped q samples | --horizon | rollout error, no mask | rollout error, masked "
        "| rollout error, unclipped data | mean state norm |"
    )
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: |")
    with tempfile.TemporaryDirectory() as tmp:
        for plant in PLANTS:
            rows = run(plant, args.clip, args.steps, horizons, not args.no_quadratic, Path(tmp))
            for horizon in horizons:
                plain, masked, clean = (
                    next(r for r in rows if r["horizon"] == horizon and r["masked"] is m) for m in (False, True, None)
                )
                print(f"| {plant} | {plain['clipped_share']:.1%} | {horizon} | {plain['rollout_error']:.3g} | "
                      f"{masked['rollout_error']:.3g} | {clean['rollout_error']:.3g} | "
                      f"{plain['mean_state_norm']:.3g} |")  # fmt: skip


if __name__ == "__main__":
    main()

"""Parts of different kinds, learned one by one and wired by name: how good are the composites?

Runs examples/parts.sh (every part trained from its own data alone with
``--structure-of``, three systems composed from examples/parts/*.toml) for each seed, and
reports, per system: the composite's one-step error against the identity predictor's (known
gains, and the last gain fitted from 4 transitions), the rollout error against the mean
state norm, and the fitted gain against the true one. Targets (issue 12): composite under
1%, rollout under 5%, each fitted gain within 1%.

    python benchmarks/parts.py [--seeds 0,1,2] [--steps 20000] [--figure docs/figures/parts_motor_arm.png]
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SYSTEMS = ("chain", "motor_arm", "rlc_pair")
TRUE_GAINS = {"chain": 1.0, "motor_arm": -1.0, "rlc_pair": -1.0}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--steps", type=int, default=20_000)
    ap.add_argument("--figure", type=Path, default=None, help="Copy the first seed's motor_arm rollout plot here.")
    args = ap.parse_args()
    seeds = [int(s) for s in args.seeds.split(",")]
    rows: dict[str, list[dict]] = {s: [] for s in SYSTEMS}
    start = time.perf_counter()
    for seed in seeds:
        with tempfile.TemporaryDirectory() as tmp:
            work = Path(tmp) / "run"
            subprocess.run(
                ["bash", str(ROOT / "examples" / "parts.sh"), str(work), str(seed), str(args.steps)],
                check=True,
                capture_output=True,
                env={**os.environ, "PHCTL_COMPILATION_CACHE": "off"},
            )
            for system in SYSTEMS:
                known = json.loads((work / f"{system}_known.json").read_text())
                fitted = json.loads((work / f"{system}_fitted.json").read_text())
                (gain,) = json.loads((work / f"{system}_gains.json").read_text()).values()
                rows[system].append(
                    {
                        "known": known["one_step_error"] / known["identity_one_step_error"],
                        "fitted": fitted["one_step_error"] / fitted["identity_one_step_error"],
                        "rollout": fitted["rollout_error"] / fitted["mean_state_norm"],
                        "rollout_known": known["rollout_error"] / known["mean_state_norm"],
                        "gain_error": abs(gain - TRUE_GAINS[system]) / abs(TRUE_GAINS[system]),
                        "power": max(known["max_power_violation"], fitted["max_power_violation"]),
                    }
                )
            if args.figure is not None and seed == seeds[0]:
                shutil.copy(work / "motor_arm.png", args.figure)
    print(
        f"{len(seeds)} run(s) (seeds {args.seeds}), {args.steps} training steps per part, "
        f"{time.perf_counter() - start:.0f} s; median [worst] over the runs"
    )
    head = (
        "system",
        "one-step / identity, known gains",
        "same, last gain fitted",
        "rollout / state norm (fitted)",
        "fitted gain's error",
        "max dH/dt - y.u",
    )
    print(" | ".join(head))
    for system, runs in rows.items():
        line = [system, _cell(runs, "known"), _cell(runs, "fitted"), _cell(runs, "rollout")]
        line += [_cell(runs, "gain_error", "{:.3%}"), _cell(runs, "power", "{:.2g}")]
        print(" | ".join(line))
    sys.stdout.flush()


def _cell(runs: list[dict], key: str, fmt: str = "{:.2%}") -> str:
    v = np.array([r[key] for r in runs])
    return f"{fmt.format(np.median(v))} [{fmt.format(v.max())}]"


if __name__ == "__main__":
    main()

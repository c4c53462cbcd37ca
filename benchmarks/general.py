"""`--structure general` on tanks integrated by scipy (Torricelli outflow; tests/helpers/tanks.py):
what the linear start buys.

One tank (1 level) and two cascaded tanks (both levels measured), in cm: one noisy training
recording of 1024 samples at 2 s (sensor noise 0.2 cm) and a validation recording of 512
samples driven by another pump signal. Each variant is trained through the CLI (a fresh
process) and rolled out over the whole validation record from its first state, scored against
the noise-free levels (``rollout --against clean``: mean Euclidean error over the record, cm;
the true model's is 0):

- ``start``: the linear start alone (one Adam step at lr 1e-12): the best linear
  port-Hamiltonian model with a constant skew J, PSD R and quadratic H;
- ``default``: the linear start, then Adam (``--steps``);
- ``no-quadratic``: Adam alone from the networks' random start (``--no-quadratic``), the same steps.

    python benchmarks/general.py [--steps 1500] [--seeds 0]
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

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from helpers.tanks import cascade_field, tank_field, write_tanks  # noqa: E402

VARIANTS = {
    "start": ("--steps", "1", "--lr", "1e-12"),
    "default": (),
    "no-quadratic": ("--no-quadratic",),
}


def _phctl(*args: object) -> str:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    p = subprocess.run([sys.executable, "-m", "phctl", *map(str, args)], capture_output=True, text=True, env=env)
    if p.returncode:
        raise SystemExit(f"phctl {' '.join(map(str, args))}: {p.stderr}")
    return p.stdout


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--steps", type=int, default=1500)
    parser.add_argument("--seeds", default="0")
    args = parser.parse_args()
    d = Path(tempfile.mkdtemp(prefix="phctl-general-"))
    store = d / "store"
    print("| system | variant | seed | validation rollout error (cm) | share | train + store, s |")
    print("| --- | --- | ---: | ---: | ---: | ---: |")
    for name, field, n, seed in (("one tank", tank_field, 1, 0), ("two tanks", cascade_field, 2, 2)):
        train, val = d / f"{n}.h5", d / f"{n}_val.h5"
        write_tanks(train, field, n, samples=1024, dt=2.0, seed=seed, noise=0.2)
        write_tanks(val, field, n, samples=512, dt=2.0, seed=seed + 10, noise=0.2)
        for variant, flags in VARIANTS.items():
            for s in args.seeds.split(","):
                steps = () if variant == "start" else ("--steps", args.steps)
                begun = time.perf_counter()
                out = _phctl("train", "--data", train, "--structure", "general", "--seed", s, *steps, *flags,
                             "--store", store, "--quiet")  # fmt: skip
                seconds = time.perf_counter() - begun
                digest = out.split()[-1]
                metrics = json.loads(
                    _phctl(
                        "rollout", digest, "--data", val, "--against", "clean", "--json", "--store", store
                    ).splitlines()[-1]
                )
                print(
                    f"| {name} | {variant} | {s} | {metrics['rollout_error']:.3f} | {metrics['rollout_share']:.4f} "
                    f"| {seconds:.1f} |",
                    flush=True,
                )


if __name__ == "__main__":
    main()

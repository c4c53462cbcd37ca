"""What the quadratic H's linear start costs a cold `train`: its programs' trace, compile and run.

Each case runs in a fresh process with the persistent cache off, on 8 trajectories of 100 noisy
steps of a 2-D oscillator (windows of 16). "host" is phctl's start: `_init_program` (the model),
then the program of the residuals and their Jacobian
(`_residuals_and_jacobian`) lowered and compiled, then Levenberg-Marquardt on the host (SciPy's),
which calls it once per step ("run" is the whole fit). "none" is the initialisation without a
start (`--no-quadratic`'s). Before 2026-12-21 the start was optimistix's Levenberg-Marquardt
traced inside `_init_program` (benchmarks/README.md, "What the linear start costs").

    python benchmarks/linear_start_compile.py
"""

from __future__ import annotations

import json
import subprocess
import sys

CASE = r"""
import json, os, sys, time
os.environ["PHCTL_COMPILATION_CACHE"] = "off"
import jax, numpy as np
from phctl.models import PHNNConfig
from phctl.training import make_windows
from phctl.training._linear import _free, _residuals_and_jacobian, prepared, linear_start
from phctl.training._loop import _init_program, seed_array
rng = np.random.default_rng(0)
t = np.arange(101) * 0.1
states = np.stack([np.stack([np.cos(2 * t + a), -2 * np.sin(2 * t + a)], 1) for a in rng.uniform(0, 6, 8)])
states = (states + 0.01 * rng.normal(size=states.shape)).astype(np.float32)
windows = make_windows(states, np.zeros((8, 100, 0), np.float32), np.full((8, 100), 0.1, np.float32), None, 16)
start = sys.argv[1] == "host"
config = PHNNConfig(2, 0, quadratic=start)
t0 = time.perf_counter()
lowered = _init_program.lower(config, None, seed_array(0))
t1 = time.perf_counter()
lowered.compile()
t2 = time.perf_counter()
model = jax.block_until_ready(_init_program(config, None, seed_array(0)))
row = {"case": sys.argv[1], "init trace+lower": t1 - t0, "init compile": t2 - t1, "init run": time.perf_counter() - t2}
if start:
    flat = np.concatenate([np.ravel(np.asarray(leaf)) for leaf in _free(model)])
    t0 = time.perf_counter()
    lowered = _residuals_and_jacobian.lower(flat, prepared(model), windows)
    t1 = time.perf_counter()
    lowered.compile()
    t2 = time.perf_counter()
    jax.block_until_ready(linear_start(model, windows))
    row.update({"start trace+lower": t1 - t0, "start compile": t2 - t1, "start run": time.perf_counter() - t2})
print(json.dumps(row))
"""


def main() -> None:
    for case in ("host", "none"):
        out = subprocess.run([sys.executable, "-c", CASE, case], capture_output=True, text=True, check=True).stdout
        row = json.loads(out.strip().splitlines()[-1])
        print("  ".join(f"{k} {v:.2f} s" if isinstance(v, float) else str(v) for k, v in row.items()), flush=True)


if __name__ == "__main__":
    main()

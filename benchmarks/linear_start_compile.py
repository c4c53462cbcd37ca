"""What the quadratic H's linear start costs a cold `train`, by Levenberg-Marquardt's linear solver,
and whether compiling two programs in two threads saves time.

Each case runs in a fresh process with the persistent cache off: one `_init_program` (the
model's initialisation, with the linear start on 8 trajectories of 100 noisy steps of a 2-D
oscillator, windows of 16) lowered, compiled and run. "none" is the initialisation without a
start. "threads" compiles two such programs (widths 32 and 33) one after the other and then
in two threads.

    python benchmarks/linear_start_compile.py
"""

from __future__ import annotations

import json
import subprocess
import sys

CASE = r"""
import json, os, sys, threading, time
os.environ["PHCTL_COMPILATION_CACHE"] = "off"
import jax, lineax as lx, numpy as np, optimistix as optx
solver = sys.argv[1]
original = optx.LevenbergMarquardt
def patched(rtol, atol, **kw):
    kw["linear_solver"] = {"qr": lx.QR(), "cholesky": lx.Normal(lx.Cholesky()), "svd": lx.SVD()}.get(solver, lx.QR())
    return original(rtol, atol, **kw)
optx.LevenbergMarquardt = patched
from phctl.models import PHNNConfig
from phctl.training import make_windows
from phctl.training._loop import _init_program, seed_array
rng = np.random.default_rng(0)
t = np.arange(101) * 0.1
states = np.stack([np.stack([np.cos(2 * t + a), -2 * np.sin(2 * t + a)], 1) for a in rng.uniform(0, 6, 8)])
states = (states + 0.01 * rng.normal(size=states.shape)).astype(np.float32)
windows = make_windows(states, np.zeros((8, 100, 0), np.float32), np.full((8, 100), 0.1, np.float32), None, 16)
def program(width, start):
    config = PHNNConfig(2, 0, width=width, quadratic=start is not None)
    t0 = time.perf_counter()
    lowered = _init_program.lower(config, None, seed_array(0), start)
    t1 = time.perf_counter()
    lowered.compile()
    t2 = time.perf_counter()
    jax.block_until_ready(_init_program(config, None, seed_array(0), start))
    return t1 - t0, t2 - t1, time.perf_counter() - t2
if solver == "threads":
    t0 = time.perf_counter(); program(32, windows); program(33, windows); one_after = time.perf_counter() - t0
    out = {}
    threads = [threading.Thread(target=lambda w=w: out.setdefault(w, program(w + 2, windows))) for w in (32, 33)]
    t0 = time.perf_counter(); [th.start() for th in threads]; [th.join() for th in threads]
    print(json.dumps({"case": solver, "one_after_the_other": one_after, "two_threads": time.perf_counter() - t0}))
else:
    trace, compile_, run = program(32, None if solver == "none" else windows)
    print(json.dumps({"case": solver, "trace_lower": trace, "compile": compile_, "run": run}))
"""


def main() -> None:
    for case in ("qr", "cholesky", "svd", "none", "threads"):
        out = subprocess.run([sys.executable, "-c", CASE, case], capture_output=True, text=True, check=True).stdout
        row = json.loads(out.strip().splitlines()[-1])
        print("  ".join(f"{k} {v:.2f} s" if isinstance(v, float) else str(v) for k, v in row.items()), flush=True)


if __name__ == "__main__":
    main()

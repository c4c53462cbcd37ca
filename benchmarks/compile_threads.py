"""How many cores one XLA compilation keeps busy here, and what two at once on threads gain.

Four programs of the same size (eight uniform draws each, like a model's initialisation) are
lowered first; then two compile one after another and two on two threads at once, each timed
by wall clock and by the process's CPU time. A ratio of CPU to wall time near the core count
means a second compilation beside it has little left to use (benchmarks/README.md, "The
stored figures compiled beside the training loop").

    python benchmarks/compile_threads.py
"""

from __future__ import annotations

import json
import time
from concurrent.futures import ThreadPoolExecutor

import jax
import numpy as np


def lowered(i: int):
    def draws(seed):
        keys = jax.random.split(jax.random.PRNGKey(seed), 8)
        return [jax.random.uniform(k, (32, 32)) * (i + 1) for k in keys]

    return jax.jit(draws).lower(np.int64(i))


def timed(work) -> tuple[float, float]:
    wall, cpu = time.perf_counter(), time.process_time()
    work()
    return time.perf_counter() - wall, time.process_time() - cpu


def main() -> None:
    jax.jit(lambda x: x + 1)(1.0)  # the backend's start-up, outside the timings
    programs = [lowered(i) for i in range(5)]
    single = timed(programs[0].compile)
    serial = timed(lambda: [p.compile() for p in programs[1:3]])
    with ThreadPoolExecutor(2) as pool:
        threads = timed(lambda: list(pool.map(lambda p: p.compile(), programs[3:5])))
    result = {
        "one": {"wall_s": single[0], "cpu_s": single[1], "cores_busy": single[1] / single[0]},
        "two_serial": {"wall_s": serial[0], "cpu_s": serial[1]},
        "two_on_threads": {"wall_s": threads[0], "cpu_s": threads[1]},
        "threads_over_serial": threads[0] / serial[0],
    }
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()

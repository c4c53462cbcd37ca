"""How fast the command line answers when no numerics are needed.

    python benchmarks/cli_latency.py [--repeats 5]

Times fresh processes of `phctl --help`, `phctl store ls` (on an empty store),
a usage error, and `python -c "import jax"` for comparison; best of REPEATS.
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time


def best(cmd, repeats):
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        subprocess.run(cmd, capture_output=True)
        times.append(time.perf_counter() - t0)
    return min(times)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    phctl = [sys.executable, "-m", "phctl"]
    with tempfile.TemporaryDirectory() as store:
        rows = [
            ("phctl --help", phctl + ["--help"]),
            ("phctl store ls", phctl + ["store", "ls", "--store", store]),
            ("phctl train --steps x (usage error)", phctl + ["train", "--steps", "x"]),
            ('python -c "import jax"', [sys.executable, "-c", "import jax"]),
        ]
        results = [(label, best(cmd, args.repeats)) for label, cmd in rows]
    print(f"{'command':<40} {'seconds':>8}")
    for label, t in results:
        print(f"{label:<40} {t:>8.3f}")


if __name__ == "__main__":
    main()

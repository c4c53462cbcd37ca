"""How fast the command line answers when no numerics are needed.

    python benchmarks/cli_latency.py [--repeats 5]

Times fresh processes of `phctl --help`, `phctl store ls` (on an empty store),
a usage error, and `python -c "import jax"` for comparison; best of REPEATS.
"""

from __future__ import annotations

import argparse
import sys
import tempfile

from timing import PHCTL, process_seconds


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as store:
        rows = [  # (label, command, its exit status)
            ("phctl --help", [*PHCTL, "--help"], 0),
            ("phctl store ls", [*PHCTL, "store", "ls", "--store", store], 0),
            ("phctl train --steps x (usage error)", [*PHCTL, "train", "--steps", "x"], 2),
            ('python -c "import jax"', [sys.executable, "-c", "import jax"], 0),
        ]
        # cache=True: the environment a user runs phctl in (none of these compiles anything).
        results = [
            (label, process_seconds(cmd, repeats=args.repeats, cache=True, returncode=code))
            for label, cmd, code in rows
        ]
    print(f"{'command':<40} {'seconds':>8}")
    for label, t in results:
        print(f"{label:<40} {t:>8.3f}")


if __name__ == "__main__":
    main()

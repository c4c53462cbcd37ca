"""How long the test suites take: the default suite (the README's ``python -m pytest``) and the
slow suite (``python -m pytest -m slow``, as ``.ci/run`` runs it), each in a process of its own,
one after the other, with their wall times, the CPU time they and their processes took, the load
average beside them, their 15 slowest tests (pytest's ``--durations=15``) and the 15 that took
the most CPU time (tests/helpers/cpu_times.py).

    python benchmarks/suite_time.py [--only default|slow] [--json out.json]

The machine's other work shows in the load averages printed beside each suite: with other
processes running, the wall times are pessimistic (the CPU times much less so). Each suite is
timed as CI runs it, with its own run's compilation cache (tests/conftest.py), so nothing one
suite compiled is reused by the other.
"""

from __future__ import annotations

import argparse
import json
import os
import re
import resource
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SUITES = {
    "default": [],  # pyproject.toml's addopts: -m 'not slow' -n 2 --dist worksteal --durations=15
    "slow": ["-m", "slow"],  # the same two workers, the slow tests only (as .ci/run runs them)
}
DURATION = re.compile(r"^\s*([0-9.]+)s (call|setup|teardown)\s+(\S+)")
SUMMARY = re.compile(r"^=* ?(\d+ (?:passed|failed|error|skipped|deselected).*?) in [0-9.]+s")


def cpu_seconds() -> float:
    """User and system CPU time of the children this process has waited for, so far."""
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def run_suite(name: str) -> dict:
    argv = [sys.executable, "-m", "pytest", *SUITES[name], "--durations=15", "-p", "no:cacheprovider", "-q"]
    argv += ["-p", "helpers.cpu_times"]
    with tempfile.NamedTemporaryFile("r", suffix=".log") as log:
        env = {**os.environ, "PHCTL_TEST_CPU_LOG": log.name}
        load_before, cpu_before = os.getloadavg(), cpu_seconds()
        start = time.perf_counter()
        done = subprocess.run(argv, capture_output=True, text=True, cwd=ROOT, env=env)
        wall = time.perf_counter() - start
        cpu = cpu_seconds() - cpu_before
        per_test = sorted(((float(t), test) for t, test in (line.split("\t", 1) for line in log)), reverse=True)
    lines = done.stdout.splitlines()
    slowest = []
    for line in lines:
        m = DURATION.match(line)
        if m:
            slowest.append({"seconds": float(m.group(1)), "when": m.group(2), "test": m.group(3)})
    summary = next((m.group(1) for line in reversed(lines) if (m := SUMMARY.search(line))), "no summary")
    return {
        "suite": name,
        "argv": " ".join(argv[1:]),
        "exit_code": done.returncode,
        "wall_s": round(wall, 1),
        "cpu_s": round(cpu, 1),
        "load_before": [round(x, 2) for x in load_before],
        "load_after": [round(x, 2) for x in os.getloadavg()],
        "summary": summary,
        "slowest": slowest[:15],
        "most_cpu": [{"cpu_s": t, "test": test.strip()} for t, test in per_test[:15]],
        "output_tail": done.stdout[-20000:],  # in the --json file only: what failed, if anything did
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--only", choices=sorted(SUITES), help="time one suite only")
    ap.add_argument("--json", help="also write the results to this file")
    args = ap.parse_args()
    results = []
    for name in SUITES:
        if args.only and name != args.only:
            continue
        r = run_suite(name)
        results.append(r)
        print(f"{name}: {r['wall_s']:.1f} s wall, {r['cpu_s']:.1f} s CPU, exit {r['exit_code']}, {r['summary']}")
        print(f"  load average before {r['load_before']}, after {r['load_after']}")
        for t in r["slowest"]:
            print(f"  {t['seconds']:8.2f} s {t['when']:<8} {t['test']}")
        print("  the most CPU time (setup, call and teardown):")
        for t in r["most_cpu"]:
            print(f"  {t['cpu_s']:8.2f} s CPU  {t['test']}")
        sys.stdout.flush()
    print(f"{len(os.sched_getaffinity(0))} cores; {time.strftime('%Y-%m-%d %H:%M')}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(results, f, indent=1)
    sys.exit(max((r["exit_code"] for r in results), default=0))


if __name__ == "__main__":
    main()

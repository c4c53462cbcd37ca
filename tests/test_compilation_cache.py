"""phctl's persistent compilation cache: reused by a second run, and the same bits."""

import os
import subprocess
import sys

import numpy as np
from helpers import h5


def test_compilation_cache_is_reused_and_changes_no_bits(tmp_path):
    import h5py

    cache = tmp_path / "cache"
    env = {**os.environ, "PHCTL_COMPILATION_CACHE": str(cache), "JAX_LOG_COMPILES": "1"}  # logs each cache hit
    states, entries, hits = [], [], []
    for run in range(2):
        out = tmp_path / f"run{run}.h5"
        p = subprocess.run(
            [
                sys.executable,
                "-m",
                "phctl",
                "simulate",
                str(out),
                "-s",
                "spring-mass-damper:m=1,k=1,b=0.5",
                "--trajectories",
                "3",
                "--steps",
                "20",
            ],
            capture_output=True,
            text=True,
            env=env,
        )
        assert p.returncode == 0, p.stderr
        entries.append(sorted(cache.iterdir()))
        hits.append(p.stderr.count("Persistent compilation cache hit"))
        with h5py.File(out) as f:
            states.append(h5.array(f, "states"))
    assert entries[0]  # the first run filled the cache
    assert entries[1] == entries[0]
    assert hits[0] == 0
    assert hits[1] > 0
    np.testing.assert_array_equal(states[0], states[1])  # a cached program computes the same bits

"""phctl's persistent compilation cache: reused by a second run, and the same bits."""

import subprocess
import sys

import numpy as np
import pytest
from helpers import h5
from helpers.scripts import cold


def test_compilation_cache_is_reused_and_changes_no_bits(tmp_path):
    import h5py

    cache = tmp_path / "cache"
    env = {**cold(), "PHCTL_COMPILATION_CACHE": str(cache), "JAX_LOG_COMPILES": "1"}  # logs each cache hit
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


def _in_units(source, out, factors, input_factor, time_factor):
    """``source``'s recording in other units: each coordinate, the input and time by a factor."""
    import shutil

    import h5py

    shutil.copy(source, out)
    with h5py.File(out, "r+") as f:
        for name, factor in (("states", np.asarray(factors)), ("controls", input_factor)):
            values = h5.array(f, name) * factor
            del f[name]
            f[name] = values
        f.attrs["dt"] = h5.number(f, "dt") * time_factor
    return out


@pytest.mark.slow
def test_a_second_recording_in_other_units_compiles_nothing_in_a_new_process(small_data, tmp_path):
    """The units are arrays of the model, not constants of its programs: after one process trains
    on a recording, a new process training on a recording of the same shapes in other units
    (every coordinate, the input and time rescaled) takes every program from the persistent
    cache, none compiled by XLA (tests/test_units.py checks the same within one process)."""
    from helpers.scripts import last_json, run_script

    first = _in_units(small_data["dir"] / "s1.h5", tmp_path / "mm.h5", [1000.0, 0.01], 50.0, 1.0)
    second = _in_units(small_data["dir"] / "s1.h5", tmp_path / "km.h5", [1e-3, 400.0], 0.2, 0.1)
    env = {**cold(), "JAX_COMPILATION_CACHE_DIR": str(tmp_path / "cache")}
    env["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0"

    def train(data):
        return ["train", "--data", data, "--steps", "20", "--units", "standardise", "--store", tmp_path / "st", "-q"]

    one = last_json(run_script("count_compiles.py", *train(first), env=env))
    assert one["code"] == 0
    assert one["cache_hits"] == 0  # the first recording compiles its programs
    assert one["cache_requests"] == len(one["programs"]) >= 3
    two = last_json(run_script("count_compiles.py", *train(second), env=env))
    assert two["code"] == 0
    assert two["cache_requests"] == len(two["programs"]) >= 3
    assert two["cache_hits"] == two["cache_requests"]  # every program from the cache

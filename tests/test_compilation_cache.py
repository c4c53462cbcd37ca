"""phctl's persistent compilation cache: reused by a second run, and the same bits."""

import subprocess
import sys

import numpy as np
import pytest
from helpers import h5
from helpers.scripts import cold

import phctl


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
    (every coordinate, the input and time rescaled) loads all four of its programs from phctl's
    own store of executables: none traced, none asked of JAX's cache, none compiled by XLA
    (tests/test_units.py checks the same within one process)."""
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
    # Every program from phctl's own store: none asked of JAX's cache, none compiled.
    assert (two["cache_requests"], two["cache_hits"], two["programs"]) == (0, 0, [])
    # The initialisation's, the linear start's, the block's and the report's executables from phctl's own store
    # (phctl/_runtime/stored.py): neither traced nor compiled.
    kept = ("_init_program", "_residuals_and_jacobian", "_block", "trained_report")
    assert not [name for name in two["traced"] + two["programs"] if any(k in name for k in kept)]


def test_a_stored_program_is_found_again_without_tracing_and_computes_the_same_bits(tmp_path):
    """phctl/_runtime/stored.py: a second process runs a stored program's executable with no
    trace and gets the same bytes; a damaged file is compiled again (the same bytes) and removed;
    a program of a function with no stable description (a lambda of the caller's) is never kept."""
    import json

    from helpers.scripts import last_json, run_script

    cache = tmp_path / "cache"
    env = {**cold(), "JAX_COMPILATION_CACHE_DIR": str(cache)}

    def traced(run) -> set[str]:  # a kept program's name carries its key: NAME__KEY
        return {name.split("__")[0] for name in run["traced"]}

    one = last_json(run_script("stored_programs.py", env=env))
    assert {"keyed", "hinted", "local"} <= traced(one)
    files = {json.loads(p.read_bytes().split(b"\n", 1)[0])["program"]: p for p in (cache / "phctl-programs").iterdir()}
    # local's lambda has no key that holds in another process; the two settings are two programs
    assert sorted(files) == ["configured", "hinted", "keyed"]
    assert len(list((cache / "phctl-programs").iterdir())) == 4
    assert one["results"]["configured"] != one["results"]["configured_other"]
    damaged = files["hinted"].read_bytes()[:-200]
    files["hinted"].write_bytes(damaged)
    two = last_json(run_script("stored_programs.py", env=env))
    assert two["results"] == one["results"]  # the same bytes, loaded or compiled
    assert not {"keyed", "configured"} & traced(two)
    assert {"hinted", "local"} <= traced(two)  # the damaged one compiled again, and the lambda's
    assert not files["hinted"].exists()  # not read again: from JAX's cache its executable would not serialise
    assert files["keyed"].exists()
    assert one["results"]["hinted_type"] == "dict"  # rebuilt from the treedef ``outputs`` gave


def test_a_stored_program_keeps_a_bounded_number_of_executables_and_releases_them():
    """phctl/_runtime/stored.py: one function called with more shapes than ``KEPT`` holds at most
    ``KEPT`` executables in memory (each holds memory mappings of its own), the least recently
    used let go first and compiled again when called again (the same result); ``release()``
    lets go of all of them, and so does ``phctl.clear_caches()``, with JAX's."""
    import jax.numpy as jnp

    from phctl._runtime import stored

    program = stored.StoredProgram(lambda x: jnp.cumsum(x) * 2.0)
    results = [np.asarray(program(np.arange(n, dtype=np.float32))) for n in range(1, stored.KEPT + 3)]
    assert program.in_memory() == stored.KEPT
    for n, result in enumerate(results, start=1):  # evicted or kept, the same values
        np.testing.assert_array_equal(np.asarray(program(np.arange(n, dtype=np.float32))), result)
        assert program.in_memory() <= stored.KEPT
    stored.release()
    assert program.in_memory() == 0
    program(np.arange(3, dtype=np.float32))
    assert program.in_memory() == 1
    phctl.clear_caches()
    assert program.in_memory() == 0

"""Fixtures. What test modules share besides fixtures is in tests/helpers/, which they import;
nothing imports this module."""

import gc
import os
import shutil
import tempfile
from pathlib import Path
from typing import Any

# phctl's persistent compilation cache in the user's home (phctl.cli.app.use_compilation_cache)
# is off: timings and results must not depend on earlier runs. Instead a run has a cache of its
# own, fresh and removed at its end, which the xdist workers and every phctl process the tests
# start share through the environment: a program one of them compiled (a train block, a rollout
# of the same shapes) the others load instead of compiling it again (a cached program computes
# the same bits, tests/test_compilation_cache.py). Tests that count what a cold process compiles
# take it out of their environment (helpers.scripts.cold); test_compilation_cache.py checks the
# cache itself with directories of its own.
os.environ["PHCTL_COMPILATION_CACHE"] = "off"
RUN_CACHE = "PHCTL_TEST_RUN_CACHE"  # set by the run's first process (xdist's controller)
_own_cache = RUN_CACHE not in os.environ
if _own_cache:
    os.environ[RUN_CACHE] = tempfile.mkdtemp(prefix="phctl-test-cache-")
os.environ["JAX_COMPILATION_CACHE_DIR"] = os.environ[RUN_CACHE]
os.environ["JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS"] = "0"  # small programs add up
# One XLA CPU thread for this process and the phctl processes tests start: the suite is
# small steps and small programs, which one thread runs faster (benchmarks/cpu_threads.py);
# the default suite takes about 10% less time. tests/test_threads.py checks phctl's own
# choice, and that the pool gives the same bits, with this unset.
os.environ.setdefault("PJRT_NPROC", "1")

import jax  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402
from helpers import S1, S2  # noqa: E402
from helpers.once import built_once  # noqa: E402
from helpers.scripts import last_json, run_script  # noqa: E402

import phctl  # noqa: E402


@pytest.fixture
def x64():
    """Exact identities are checked in float64."""
    with jax.enable_x64(True):
        yield


@pytest.fixture
def on_two_cpu_devices():
    """Run a script of tests/scripts/ in a fresh process with two CPU devices; the JSON of its last
    stdout line."""

    def run(script: str, *args: object) -> Any:
        flags = f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count=2".strip()
        env = {**os.environ, "XLA_FLAGS": flags, "JAX_PLATFORMS": "cpu"}
        p = run_script(script, *args, env=env)
        assert p.returncode == 0, p.stderr
        return last_json(p)

    return run


@pytest.fixture
def cli(capsys):
    """phctl in-process (fast): returns (exit code, stdout, stderr)."""
    from phctl.cli import main

    def call(*args):
        capsys.readouterr()
        code = main([str(a) for a in args])
        out, err = capsys.readouterr()
        return code, out, err

    return call


@pytest.fixture(autouse=True, scope="module")
def _release_programs_after_each_module():
    """Drop the compiled programs JAX keeps in this process once a test module is done.

    Each program XLA compiles for the CPU holds memory mappings of its own until it is released,
    and a process may hold at most vm.max_map_count (65,530 by default) of them: a worker that
    ran half of the slow suite held 64,000 and crashed in XLA (a segmentation fault serialising
    a program for the persistent cache). Released here, a later module that needs a program
    again loads it from the run's persistent cache instead of compiling it. phctl's own stored
    programs (phctl/_runtime/stored.py) are released with them."""
    yield
    phctl.clear_caches()  # JAX's and phctl's stored programs'
    gc.collect()


# The default run's XLA backend at optimisation level 0: it compiles hundreds of small programs
# and runs most of them a few times, so LLVM's passes cost more than they save (default suite
# 257.6 s against 299.9 s, one run each on 2 cores, 2026-12-24; benchmarks/README.md, "The
# default suite at XLA's optimisation level 0"). The bits differ from level 3's (a 2,000-step
# train hashes differently), so the slow suite, which trains longest, keeps XLA's default: it
# checks what users run. A run's processes and the phctl processes it starts all see the same
# flag; set XLA_FLAGS yourself to choose otherwise.
FAST_COMPILE = "--xla_backend_optimization_level=0"


def pytest_configure(config: pytest.Config) -> None:
    """Before any test module is imported (JAX reads XLA_FLAGS when its backend starts)."""
    if "XLA_FLAGS" not in os.environ and (config.option.markexpr or "").replace(" ", "") == "notslow":
        os.environ["XLA_FLAGS"] = FAST_COMPILE


def pytest_unconfigure(config: pytest.Config) -> None:
    if _own_cache:
        shutil.rmtree(os.environ[RUN_CACHE], ignore_errors=True)


def _build_small_data(d: Path) -> None:
    from phctl.cli import main

    store = d / "store"
    assert main(["simulate", str(d / "s1.h5"), "-s", S1, "--trajectories", "8", "--steps", "60", "--seed", "1"]) == 0
    assert (
        main(
            [
                "simulate",
                str(d / "s2.h5"),
                "-s",
                S2,
                "--trajectories",
                "8",
                "--steps",
                "60",
                "--control",
                "sine",
                "--seed",
                "2",
            ]
        )
        == 0
    )
    assert main(["chain-coupling", "2", str(d / "C.npy")]) == 0
    assert (
        main(
            [
                "simulate",
                str(d / "c.h5"),
                "-s",
                S1,
                "-s",
                S2,
                "--coupling",
                str(d / "C.npy"),
                "--trajectories",
                "4",
                "--steps",
                "60",
                "--control",
                "sine",
                "--control-on",
                "2",
                "--seed",
                "3",
            ]
        )
        == 0
    )
    for i in (1, 2):
        assert (
            main(
                [
                    "train",
                    "--data",
                    str(d / f"s{i}.h5"),
                    "--steps",
                    "300",
                    "--name",
                    f"m{i}",
                    "--store",
                    str(store),
                    "-q",
                ]
            )
            == 0
        )


@pytest.fixture(scope="session")
def small_data(tmp_path_factory):
    """Small datasets and two briefly trained submodels in a store, made through the CLI, once a
    run (each worker has its own copy)."""
    d = built_once(tmp_path_factory, "data", _build_small_data)
    return {"dir": d, "store": d / "store", "C": np.load(d / "C.npy")}

import os
import subprocess
import sys

# Every test compiles afresh: phctl's persistent compilation cache (see
# phctl.cli.app.use_compilation_cache) would make timings and stderr depend on earlier
# runs; tests/test_compilation_cache.py checks the cache itself with a directory of its own.
os.environ["PHCTL_COMPILATION_CACHE"] = "off"
# One XLA CPU thread for this process and the phctl processes tests start: the suite is
# small steps and small programs, which one thread runs faster (benchmarks/cpu_threads.py);
# the default suite takes about 10% less time. tests/test_threads.py checks phctl's own
# choice, and that the pool gives the same bits, with this unset.
os.environ.setdefault("PJRT_NPROC", "1")

import jax  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

S1 = "spring-mass-damper:m=1,k=1.2,b=1.7"
S2 = "spring-mass-damper:m=1,k=1.5,b=1.7"


@pytest.fixture
def x64():
    """Exact identities are checked in float64."""
    with jax.enable_x64(True):
        yield


def rounding(dtype, scale=1.0, terms=1) -> float:
    """How far rounding moves a quantity that is zero in exact arithmetic (a power violation, a
    skew residual, a difference of two programs' results): the gamma_n bound of a sum of ``terms``
    products whose absolute values add up to ``scale``, 2 * terms * eps(dtype) * scale. Compare
    such quantities absolutely against this: a tolerance relative to the quantity itself fails
    whenever rounding lands on the other side of zero."""
    return 2.0 * terms * float(np.finfo(dtype).eps) * float(scale)


def power_rounding(model, x, u) -> float:
    """rounding() for model.power_violation(x, u) = h . f - y . u, in x's dtype, at the size of
    the products it sums (h = grad H(x), f the vector field, y the output)."""
    h, f, y = model.grad_hamiltonian(x), model.vector_field(x, u), model.output(x)
    magnitude = np.sum(np.abs(np.asarray(h) * np.asarray(f))) + np.sum(np.abs(np.asarray(y) * np.asarray(u)))
    return rounding(np.asarray(x).dtype, magnitude, terms=len(h) + len(u))


def cli_power_rounding(metrics: dict, terms: int, dtype=np.float32) -> float:
    """rounding() for a ``phctl rollout --json`` max power violation, which has no model at hand:
    ``terms`` (n + m) products of the size of the squared state norm (h and f are about as large
    as x for the O(1) parameters the tests use)."""
    return rounding(dtype, max(1.0, metrics["mean_state_norm"]) ** 2, terms=terms)


def run_cli(*args, cwd=None):
    """phctl as a user runs it: a real process. Returns (exit code, stdout, stderr)."""
    p = subprocess.run([sys.executable, "-m", "phctl", *map(str, args)], capture_output=True, text=True, cwd=cwd)
    return p.returncode, p.stdout, p.stderr


@pytest.fixture
def on_two_cpu_devices():
    """Run Python code in a fresh process with two CPU devices; the JSON of its last stdout line."""
    import json

    def run(code: str) -> dict:
        env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=2", "JAX_PLATFORMS": "cpu"}
        p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, env=env)
        assert p.returncode == 0, p.stderr
        return json.loads(p.stdout.strip().splitlines()[-1])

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


@pytest.fixture(scope="session")
def small_data(tmp_path_factory):
    """Small datasets and two briefly trained submodels in a store, made through the CLI."""
    from phctl.cli import main

    d = tmp_path_factory.mktemp("data")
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
    return {"dir": d, "store": store, "C": np.load(d / "C.npy")}

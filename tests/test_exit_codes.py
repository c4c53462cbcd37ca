"""One mistake of each kind through every command that can make it: the documented exit code
(docs/cli.md, "Errors and exit codes"), and one line on stderr.

2: the command line (an unknown, malformed, out-of-range, non-finite, repeated or conflicting
flag, an output on an input); 3: an input file's content; 4: an unknown model; 5: store damage;
6: a numerical failure on valid inputs; 7: a newer format; 8: an output that cannot be written.
Every case is refused before anything is compiled, but the one numerical failure (a two-step
simulation), so the module stays fast.
"""

import shutil
import tarfile

import h5py
import numpy as np
import pytest
from helpers import S1

from phctl.data import RANGES, Trajectories, check_range
from phctl.errors import InvalidInputError

LABELS = {
    2: "usage error",
    3: "invalid input",
    4: "unknown model",
    5: "store damaged",
    6: "numerical failure",
    7: "newer format",
    8: "write failed",
}
COMMANDS = ["simulate", "train", "compose", "fit-coupling", "rollout", "calibrate", "estimate", "control"]
COMMANDS += ["bound", "chain-coupling", "demo", "kinds", "import-csv", *(f"store {v}" for v in ("ls", "show"))]
COMMANDS += [f"store {v}" for v in ("verify", "gc", "name", "unname", "export", "import")]

# {d}: the small_data directory; {f}: this module's files; {s}: small_data's store (m1, m2,
# known); {damaged}: a copy of it with m1's object damaged; {o}: a directory for outputs.
TRAIN = ("train", "--data", "{d}/s1.h5", "--store", "{s}", "-q")
ROLLOUT = ("rollout", "m1", "--data", "{d}/s1.h5", "--store", "{s}")
FIT = ("fit-coupling", "m1", "m2", "--data", "{d}/c.h5", "--store", "{s}", "-q")
SIMULATE = ("simulate", "{o}/x.h5", "-s", S1, "--steps", "5")
CONTROL = ("control", "--oracle", "-s", S1, "--steps", "2")
ESTIMATE = ("estimate", "known", "--store", "{s}")
CASES = [
    # 2: an unknown flag, in every command
    *[((*c.split(), "--bogus"), 2) for c in COMMANDS],
    # 2: malformed
    ((*TRAIN, "--steps", "x"), 2),
    ((*TRAIN, "--seeds", "3-1"), 2),
    ((*TRAIN, "--horizon", "1:x"), 2),
    ((*SIMULATE, "--control-on", "x"), 2),
    ((*CONTROL, "--target", "0=1", "--x0", "0,x"), 2),
    ((*CONTROL, "--target", "0"), 2),
    ((*FIT, "--method", "newton"), 2),
    ((*CONTROL, "--target", "0=1", "--controller", "pid"), 2),
    # 2: out of range
    ((*TRAIN, "--steps", "0"), 2),
    ((*TRAIN, "--batch-size", "0"), 2),
    ((*TRAIN, "--val-fraction", "1.5"), 2),
    ((*TRAIN, "--patience", "-1"), 2),
    ((*TRAIN, "--eval-every", "-1"), 2),
    ((*TRAIN, "--width", "0"), 2),
    ((*TRAIN, "--periodic", "7"), 2),
    ((*TRAIN, "--horizon", "80"), 2),  # beyond the data's 60 transitions
    ((*TRAIN, "--devices", "0"), 2),
    ((*TRAIN, "--seed", "-1"), 2),
    ((*TRAIN, "--steps", "99999999999999999999999"), 2),  # beyond int64
    ((*FIT, "--transitions", "0"), 2),
    ((*FIT, "--transitions", "100000"), 2),
    ((*FIT, "--horizon", "0"), 2),
    ((*FIT, "--state-dependent", "--width", "0"), 2),
    ((*ROLLOUT, "--plot", "{o}/p.png", "--plot-trajectory", "8"), 2),
    ((*ESTIMATE, "--states", "0"), 2),
    ((*ESTIMATE, "--steps", "0"), 2),
    ((*ESTIMATE, "--seed", "-1"), 2),
    (("bound", "known", "--data", "{d}/c.h5", "--store", "{s}", "--max-points", "0"), 2),
    (("bound", "known", "--data", "{d}/c.h5", "--store", "{s}", "--norm", "l1"), 2),
    ((*SIMULATE, "--trajectories", "0"), 2),
    ((*SIMULATE, "--dt", "0"), 2),
    ((*SIMULATE, "--seed", "-1"), 2),
    ((*SIMULATE, "--control-on", "5"), 2),
    ((*CONTROL, "--target", "0=1", "--horizon", "0"), 2),
    ((*CONTROL, "--target", "0=1", "--u-max", "-1"), 2),
    ((*CONTROL, "--target", "0=1", "--x0", "0,0,0"), 2),
    ((*CONTROL, "--target", "5=1"), 2),
    (("chain-coupling", "0", "{o}/C.npy"), 2),
    (("demo", "--steps", "0", "--store", "{o}/demo"), 2),
    (("demo", "--transitions", "0", "--store", "{o}/demo"), 2),
    # 2: not finite in the compute dtype (float32; float64 with --x64)
    ((*CONTROL, "--target", "0=1", "--x0", "nan,0"), 2),
    ((*CONTROL, "--target", "0=1", "--x0", "1e308,1e308"), 2),
    ((*CONTROL, "--target", "0=inf"), 2),
    ((*CONTROL, "--target", "0=1e39"), 2),
    ((*CONTROL, "--target", "0=1", "--controller", "damping", "--gain", "nan"), 2),
    ((*CONTROL, "--target", "0=1", "--u-max", "inf"), 2),
    ((*CONTROL, "--target", "0=1", "--dt", "1e39"), 2),
    ((*CONTROL, "--target", "0=1", "--input-weight", "nan"), 2),
    ((*CONTROL, "--target", "0=1", "--tolerance", "inf"), 2),
    ((*CONTROL, "--target", "0=1", "--x0-range", "1e39"), 2),
    ((*TRAIN, "--lr", "nan"), 2),
    ((*TRAIN, "--lr", "1e39"), 2),
    ((*TRAIN, "--val-fraction", "nan"), 2),
    ((*FIT, "--state-dependent", "--lr", "inf"), 2),
    ((*SIMULATE, "--dt", "inf"), 2),
    ((*SIMULATE, "--noise", "nan"), 2),
    ((*SIMULATE, "--x0-range", "1e39"), 2),
    # 2: repeated or conflicting
    ((*CONTROL, "--target", "0=1", "--target", "0=2"), 2),
    ((*CONTROL, "--target", "x[1]=1", "--target", "1=0"), 2),  # by name, then by index
    ((*CONTROL, "--target", "0=1", "--target", "*=0"), 2),
    ((*CONTROL, "--target", "0=1", "--drive", "0", "--drive", "u[0]"), 2),
    ((*CONTROL, "--target", "0=1", "--steps", "3"), 2),  # --steps twice
    (("control", "m1", *CONTROL[1:], "--target", "0=1", "--store", "{s}"), 2),  # a model and --oracle
    ((*TRAIN, "--steps", "5", "--steps", "6"), 2),
    ((*TRAIN, "--quadratic", "--no-quadratic"), 2),
    ((*TRAIN, "--vectorize"), 2),
    ((*TRAIN, "--refine", "5"), 2),
    ((*TRAIN, "--structure-of", "spring-mass-damper", "--periodic", "0"), 2),
    ((*FIT, "--chain", "--mask", "{f}/mask.npy"), 2),
    ((*FIT, "--state-dependent", "--out", "{o}/C.npy"), 2),
    (("compose", "m1", "--spec", "{f}/system.toml", "--store", "{s}"), 2),
    (("simulate", "{o}/x.h5", "-s", S1, "-s", S1), 2),  # two subsystems and no --coupling
    ((*ROLLOUT, "--plot-trajectory", "1"), 2),  # needs --plot
    ((*ROLLOUT, "--json", "--json"), 2),
    (("store", "ls", "--store", "{s}", "--json", "--json"), 2),
    ((*ROLLOUT, "--out", "{d}/s1.h5"), 2),  # the output is the input
    # 3: an input file's content
    (("train", "--data", "{f}/text.h5", "--store", "{o}/s", "-q"), 3),
    (("train", "--data", "{f}/huge.h5", "--store", "{o}/s", "-q"), 3),  # refused at load: 1e25
    (("train", "--data", "{f}/tiny.h5", "--store", "{o}/s", "-q"), 3),  # refused at load: 1e-30
    (("rollout", "m1", "--data", "{f}/huge.h5", "--store", "{s}"), 3),
    (("fit-coupling", "m1", "m2", "--data", "{f}/huge_c.h5", "--store", "{s}", "-q"), 3),
    (("rollout", "m1", "--data", "{d}/c.h5", "--store", "{s}"), 3),  # the model's dimensions are not the data's
    (("compose", "m1", "m2", "--coupling", "{f}/asym.npy", "--store", "{s}"), 3),
    (("simulate", "{o}/x.h5", "--spec", "{f}/broken.toml"), 3),
    (("import-csv", "{f}/bad.csv", "{o}/x.h5", "--time", "t", "--states", "q"), 3),
    (("store", "import", "{f}/bad.tar", "--store", "{o}/s"), 3),
    (("calibrate", "m1", "--data", "{d}/s1.h5", "--store", "{s}"), 3),  # not an ensemble
    (ESTIMATE, 3),  # a composite, not a composite ensemble
    (("bound", "m1", "--data", "{d}/c.h5", "--store", "{s}"), 3),  # not a composite
    # 4: an unknown model
    (("rollout", "nosuch", "--data", "{d}/s1.h5", "--store", "{s}"), 4),
    (("compose", "m1", "nosuch", "--coupling", "{d}/C.npy", "--store", "{s}"), 4),
    (("estimate", "nosuch", "--store", "{s}"), 4),
    (("control", "nosuch", "-s", S1, "--target", "0=1", "--store", "{s}"), 4),
    (("store", "show", "nosuch", "--store", "{s}"), 4),
    # 5: store damage
    (("store", "verify", "--store", "{damaged}"), 5),
    (("rollout", "m1", "--data", "{d}/s1.h5", "--store", "{damaged}"), 5),
    # 6: a numerical failure on valid inputs (finite in float64, beyond it once simulated)
    (("simulate", "{o}/x.h5", "-s", S1, "--trajectories", "1", "--steps", "2", "--x0-range", "1e300", "--x64"), 6),
    # 7: a newer format
    (("rollout", "m1", "--data", "{f}/newer.h5", "--store", "{s}"), 7),
    # 8: an output cannot be written
    (("chain-coupling", "2", "{o}/missing/C.npy"), 8),
    (("store", "export", "m1", "-o", "{o}/missing/m.tar", "--store", "{s}"), 8),
]


REPEATABLE = {"-s", "--subsystem", "--target", "--drive"}


def _repeats(args) -> bool:
    """Whether ``args`` give a single-valued flag twice (``--no-X`` is ``--X``'s other form)."""
    flags = [a.replace("--no-", "--") for a in args if a.startswith("-") and not a[1:2].isdigit()]
    return any(flags.count(f) > 1 for f in flags if f not in REPEATABLE)


@pytest.fixture(scope="module")
def files(small_data, tmp_path_factory):
    """Hostile inputs beside small_data's: the data scaled out of float32's range, a text file
    named .h5, a file of a newer schema, a non-skew coupling, a broken system file, CSV and
    bundle; a store with the known composite, and a copy of it with m1 damaged."""
    f = tmp_path_factory.mktemp("exit_codes")
    d = small_data["dir"]
    for name, source, factor in (("huge", "s1", 1e25), ("tiny", "s1", 1e-30), ("huge_c", "c", 1e25)):
        shutil.copy(d / f"{source}.h5", f / f"{name}.h5")
        with h5py.File(f / f"{name}.h5", "r+") as h:
            states = np.asarray(h["states"]) * factor
            del h["states"]
            h["states"] = states
    (f / "text.h5").write_text("not hdf5")
    with h5py.File(f / "newer.h5", "w") as h:
        h["states"], h.attrs["dt"] = np.zeros((2, 5, 2)), 0.01
        h.attrs["schema"], h.attrs["schema_version"] = "phctl.trajectories", 99
    np.save(f / "asym.npy", np.abs(small_data["C"]))
    np.save(f / "mask.npy", np.ones((2, 2)))
    (f / "system.toml").write_text('coupling = "chain"\n[[subsystem]]\nmodel = "m1"\n')
    (f / "broken.toml").write_text("not = [toml")
    (f / "bad.csv").write_text("t,q\n0,1\n0,2\n")  # a time that does not increase
    with tarfile.open(f / "bad.tar", "w"):
        pass
    from phctl.cli import main

    store = small_data["store"]
    assert main(["compose", "m1", "m2", "--coupling", str(d / "C.npy"), "--name", "known", "--store", str(store)]) == 0
    damaged = f / "damaged"
    shutil.copytree(store, damaged)
    target = (damaged / "refs" / "m1").read_text().strip()
    obj = damaged / "objects" / target[:2] / target[2:]
    body = bytearray(obj.read_bytes())
    body[-1] ^= 0xFF
    obj.chmod(0o644)
    obj.write_bytes(bytes(body))
    return {"d": d, "f": f, "s": store, "damaged": damaged}


@pytest.mark.parametrize(("args", "expected"), CASES, ids=lambda v: " ".join(v)[:70] if isinstance(v, tuple) else v)
def test_each_mistake_has_its_code_in_one_line(cli, files, tmp_path, args, expected):
    code, _, err = cli(*(a.format(**files, o=tmp_path) for a in args))
    assert code == expected, err
    assert len(err.splitlines()) == 1, err
    assert err.startswith(f"phctl: {LABELS[expected]}: "), err
    assert ("is given 2 times" in err) == _repeats(args), err  # refused for the mistake the case makes
    assert not (tmp_path / "x.h5").exists()


def test_data_out_of_range_are_refused_before_training_compiles(cli, files, tmp_path, monkeypatch):
    import phctl.workflows.training as training

    def compile_and_train(*args, **kwargs):
        raise AssertionError("the data should have been refused as they were read")

    monkeypatch.setattr(training, "_fit", compile_and_train)
    code, _, err = cli("train", "--data", files["f"] / "huge.h5", "--store", tmp_path / "s", "-q")
    assert code == 3, err
    assert "huge.h5: state coordinate 0 has magnitude (RMS)" in err
    assert "float32 learns and predicts states of about 1e-15 to 1e+15" in err
    assert "--x64" in err


@pytest.mark.parametrize("x64", [False, True])
def test_the_data_range_is_checked_per_coordinate_at_its_bounds(x64):
    lo, hi = RANGES["float64" if x64 else "float32"]
    states = np.ones((2, 11, 3))
    states[..., 1] = 0.0  # zero throughout: left alone
    for inside in (lo, hi):
        check_range(Trajectories(states * [1, 1, inside], None, 0.01), "x.h5", x64=x64)
    for outside in (lo / 10, hi * 10):
        with pytest.raises(InvalidInputError, match=r"x\.h5: state coordinate 2 has magnitude") as e:
            check_range(Trajectories(states * [1, 1, outside], None, 0.01), "x.h5", x64=x64)
        assert f"about {lo:g} to {hi:g}" in str(e.value)
        assert ("x64" in str(e.value)) != x64  # float32's remedy: float64


def test_the_help_lists_every_exit_code(cli):
    """phctl --help's exit codes come from EXIT_CODES: every code, none missing (7 and 8 were)."""
    import re

    from phctl.errors import EXIT_CODES

    code, out, _ = cli("--help")
    assert code == 0
    listed = " ".join(out.split()).split("Exit codes: ")[1]
    assert [int(c) for c in re.findall(r"(?:^|; )(\d+) ", listed)] == list(EXIT_CODES)


def test_a_process_ends_with_the_code_after_its_exit_handlers_and_its_output():
    """phctl's process skips the interpreter's teardown (``cli.app.exit_now``), not what comes
    before it: the exit handlers run (JAX's among them), buffered output reaches the pipe, and the
    code is main's; a real process of a usage error exits 2 with its one line."""
    import subprocess
    import sys

    script = (
        "import atexit, sys\n"
        "from phctl.cli.app import exit_now\n"
        "atexit.register(lambda: print('handler ran', file=sys.stderr))\n"
        "sys.stdout.write('buffered, no newline')\n"
        "exit_now(3)\n"
    )
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True)
    assert (done.returncode, done.stdout, done.stderr) == (3, "buffered, no newline", "handler ran\n")
    done = subprocess.run([sys.executable, "-m", "phctl", "kinds", "--nope"], capture_output=True, text=True)
    assert done.returncode == 2
    assert done.stderr.count("\n") == 1
    assert "usage error" in done.stderr
    done = subprocess.run([sys.executable, "-m", "phctl", "kinds"], capture_output=True, text=True)
    assert done.returncode == 0
    assert done.stdout.endswith("\n")
    assert len(done.stdout.splitlines()) > 3

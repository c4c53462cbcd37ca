"""No output overwrites an input (issue 42): an output path that is one of the command's inputs (the
same path, a symbolic link to it, a hard link of it), or another of its outputs, is a usage error
(exit 2) before anything is read or written; an output in a directory that does not exist is exit 8.

Every refusal here comes before a model or a data file is read, so the inputs are small files and a
store of known parts (no training): the whole module takes seconds.
"""

import os
import shutil
from pathlib import Path

import pytest
from helpers import S1, S2

from phctl.errors import UsageError
from phctl.io.paths import refuse_overwriting_inputs, refuse_paths_inside, same_file

KNOWN_PARTS = """
[[part]]
name = "a"
spec = "spring-mass-damper:m=1,k=1.2,b=1.7"
known = true
[[part]]
name = "b"
spec = "spring-mass-damper:m=1,k=1.5,b=1.7"
known = true
[[connect]]
a = "a.p"
b = "b.p"
gain = "fit"
"""

SYSTEM = f"""
coupling = "C.npy"
[[subsystem]]
spec = "{S1}"
[[subsystem]]
spec = "{S2}"
"""


@pytest.fixture(scope="module")
def originals(tmp_path_factory):
    """Inputs of every kind a command reads, written once (each test works on a copy)."""
    from phctl.cli import main

    d = tmp_path_factory.mktemp("inputs")
    (d / "in.csv").write_text("t,q,p\n0,1,0\n0.1,0.9,-0.1\n0.2,0.8,-0.2\n")
    (d / "sys.toml").write_text(SYSTEM)
    (d / "parts.toml").write_text(KNOWN_PARTS)
    assert main(["chain-coupling", "2", str(d / "C.npy")]) == 0
    shutil.copy(d / "C.npy", d / "mask.npy")  # any file will do: it is never read
    assert (
        main(["simulate", str(d / "s.h5"), "--spec", str(d / "sys.toml"), "--trajectories", "2", "--steps", "5"]) == 0
    )
    store = d / "store"
    (d / "known.toml").write_text(KNOWN_PARTS.replace('"fit"', "1.0"))
    assert main(["compose", "--spec", str(d / "known.toml"), "--name", "k", "--store", str(store)]) == 0
    assert main(["store", "export", "k", "-o", str(d / "bundle.tar"), "--store", str(store)]) == 0
    return d


@pytest.fixture
def d(originals, tmp_path):
    work = tmp_path / "work"
    shutil.copytree(originals, work)
    return work


def _snapshot(d: Path) -> dict[str, tuple[bytes, int]]:
    """Every file under d (hidden ones too, links as links): its bytes and mtime."""
    seen = {}
    for p in sorted(d.rglob("*")):
        if p.is_symlink():
            seen[str(p.relative_to(d))] = (os.readlink(p).encode(), 0)
        elif p.is_file():
            seen[str(p.relative_to(d))] = (p.read_bytes(), p.stat().st_mtime_ns)
    return seen


def _object(d: Path) -> str:
    """The store path of one object of the store of known parts."""
    return str(next(p for p in sorted((d / "store" / "objects").rglob("*")) if p.is_file()).relative_to(d))


# (command line, the input it must not overwrite): {in} is that input, {o} the output path that
# names it, {d} the directory of the other inputs.
STORE = ("--store", "{d}/store")
CASES = {
    "import-csv": (("import-csv", "{in}", "{o}", "--time", "t", "--states", "q,p"), "in.csv"),
    "simulate --coupling": (
        ("simulate", "{o}", "-s", S1, "-s", S2, "--coupling", "{in}", "--trajectories", "2", "--steps", "5"),
        "C.npy",
    ),
    "simulate --spec": (("simulate", "{o}", "--spec", "{in}", "--trajectories", "2", "--steps", "5"), "sys.toml"),
    "simulate, the spec's coupling": (
        ("simulate", "{o}", "--spec", "{d}/sys.toml", "--trajectories", "2", "--steps", "5"),
        "C.npy",
    ),
    "fit-coupling --data": (("fit-coupling", "k", "k", "--data", "{in}", "--out", "{o}", *STORE), "s.h5"),
    "fit-coupling --mask": (
        ("fit-coupling", "k", "k", "--data", "{d}/s.h5", "--mask", "{in}", "--out", "{o}", *STORE),
        "mask.npy",
    ),
    "fit-coupling --spec": (
        ("fit-coupling", "--spec", "{in}", "--data", "{d}/s.h5", "--out", "{o}", *STORE),
        "parts.toml",
    ),
    "rollout --out": (("rollout", "k", "--data", "{in}", "--out", "{o}", *STORE), "s.h5"),
    "rollout --plot": (("rollout", "k", "--data", "{in}", "--plot", "{o}", *STORE), "s.h5"),
    "control --coupling": (
        ("control", "--oracle", "-s", S1, "-s", S2, "--coupling", "{in}", "--target", "0=0", "--out", "{o}"),
        "C.npy",
    ),
    "control --spec": (("control", "--oracle", "--spec", "{in}", "--target", "0=0", "--plot", "{o}"), "sys.toml"),
    "control, the spec's coupling": (
        ("control", "--oracle", "--spec", "{d}/sys.toml", "--target", "0=0", "--out", "{o}"),
        "C.npy",
    ),
}
# A bundle is never written over the store's own files, nor read from among them (import writes them).
STORE_CASES = {
    "store export over an object": (("store", "export", "k", "-o", "{o}", *STORE), "object"),
    "store export over a name": (("store", "export", "k", "-o", "{o}", *STORE), "store/refs/k"),
    "store import from among the objects": (("store", "import", "{o}", *STORE), "bundle in the objects"),
}


def _output(d: Path, target: Path, how: str) -> Path:
    """A path naming ``target``: itself, a symbolic link to it, or a hard link of it."""
    if how == "same path":
        return target
    link = d / f"link-{how.replace(' ', '-')}{target.suffix}"
    if how == "symlink":
        link.symlink_to(target)
    else:
        os.link(target, link)
    return link


def _refused(cli, d: Path, args, protected: Path, output: Path, expected: str):
    before = _snapshot(d)
    mtime, data = protected.stat().st_mtime_ns, protected.read_bytes()
    words = [a.format(d=d, o=output, **{"in": protected}) for a in args]
    code, out, err = cli(*words)
    assert code == 2, err
    assert out == ""
    assert len(err.strip().splitlines()) == 1, err
    assert expected in err, err
    assert "nothing was written" in err, err
    assert protected.read_bytes() == data
    assert protected.stat().st_mtime_ns == mtime
    assert _snapshot(d) == before  # nothing else written either: no output, no temporary file, no store
    return err


@pytest.mark.parametrize("how", ["same path", "symlink", "hard link"])
@pytest.mark.parametrize("case", list(CASES))
def test_an_output_never_overwrites_an_input(cli, d, case, how):
    args, name = CASES[case]
    protected = d / name
    output = _output(d, protected, how)
    err = _refused(cli, d, args, protected, output, "would overwrite the input")
    assert str(output) in err
    if how != "same path":
        assert f"is the same file as {protected}" in err


def test_the_message_names_both_flags(cli, d):
    err = _refused(cli, d, CASES["rollout --out"][0], d / "s.h5", d / "s.h5", "")
    assert f"--out would overwrite the input --data ({d / 's.h5'})" in err
    err = _refused(cli, d, CASES["import-csv"][0], d / "in.csv", d / "in.csv", "")
    assert f"OUT.h5 would overwrite the input IN.csv ({d / 'in.csv'})" in err
    err = _refused(cli, d, CASES["simulate, the spec's coupling"][0], d / "C.npy", d / "C.npy", "")
    assert "the input coupling file the system file names" in err


@pytest.mark.parametrize("how", ["same path", "symlink"])
@pytest.mark.parametrize("case", list(STORE_CASES))
def test_a_bundle_never_overwrites_the_store(cli, d, case, how):
    args, name = STORE_CASES[case]
    if name == "object":
        protected = d / _object(d)
    elif name == "bundle in the objects":
        protected = d / "store" / "objects" / "bundle.tar"
        shutil.copy(d / "bundle.tar", protected)
    else:
        protected = d / name
    output = _output(d, protected, how)
    _refused(cli, d, args, protected, output, "lies inside the objects and names of store")


@pytest.mark.parametrize("existing", [False, True])
@pytest.mark.parametrize(
    "args",
    [
        ("rollout", "k", "--data", "{d}/s.h5", "--out", "{o}", "--plot", "{o}", *STORE),
        ("control", "--oracle", "--spec", "{d}/sys.toml", "--target", "0=0", "--out", "{o}", "--plot", "{o}"),
    ],
    ids=["rollout", "control"],
)
def test_two_outputs_are_never_one_file(cli, d, args, existing):
    output = d / "x.png"
    if existing:
        output.write_bytes(b"an old figure")
        before = _snapshot(d)
        err = _refused(cli, d, args, output, output, "are the same file")
    else:
        before = _snapshot(d)
        code, _, err = cli(*(a.format(d=d, o=output) for a in args))
        assert code == 2, err
        assert len(err.strip().splitlines()) == 1, err
        assert "are the same file" in err
        assert _snapshot(d) == before
    assert "--plot and --out are the same file" in err
    assert "give each output its own path; nothing was written" in err
    assert _snapshot(d) == before


@pytest.mark.parametrize(
    "args",
    [
        ("import-csv", "{d}/in.csv", "{o}/x.h5", "--time", "t", "--states", "q,p"),
        ("simulate", "{o}/x.h5", "--spec", "{d}/sys.toml", "--trajectories", "2", "--steps", "5"),
        ("chain-coupling", "2", "{o}/C.npy"),
        ("fit-coupling", "k", "k", "--data", "{d}/s.h5", "--out", "{o}/C.npy", *STORE),
        ("rollout", "k", "--data", "{d}/s.h5", "--out", "{o}/p.h5", *STORE),
        ("rollout", "k", "--data", "{d}/s.h5", "--plot", "{o}/p.png", *STORE),
        ("control", "--oracle", "--spec", "{d}/sys.toml", "--target", "0=0", "--out", "{o}/x.h5"),
        ("store", "export", "k", "-o", "{o}/k.tar", *STORE),
    ],
    ids=[
        "import-csv",
        "simulate",
        "chain-coupling",
        "fit-coupling",
        "rollout --out",
        "rollout --plot",
        "control",
        "store export",
    ],
)
def test_an_output_in_a_missing_directory_is_exit_8(cli, d, args):
    missing = d / "nodir"
    before = _snapshot(d)
    code, out, err = cli(*(a.format(d=d, o=missing) for a in args))
    assert code == 8, err
    assert out == ""
    assert len(err.strip().splitlines()) == 1, err
    assert f"directory {missing} does not exist; nothing was written" in err, err
    assert not missing.exists()
    assert _snapshot(d) == before


def test_the_checks_for_library_callers(tmp_path):
    a, b = tmp_path / "a.h5", tmp_path / "b.h5"
    a.write_bytes(b"a")
    b.write_bytes(b"b")
    assert same_file(a, a)
    assert not same_file(a, b)
    assert same_file(tmp_path / "new.h5", tmp_path / "." / "new.h5")  # neither exists: the resolved paths
    refuse_overwriting_inputs({"out": b, "plot": None}, {"data": a, "mask": object()})  # distinct: fine
    with pytest.raises(UsageError) as refused:
        refuse_overwriting_inputs({"out": tmp_path / ".." / tmp_path.name / "a.h5"}, {"data": a})
    assert refused.value.params == ("out", "data")  # the command line writes --out and --data
    assert str(refused.value).startswith("out would overwrite the input data (")
    with pytest.raises(UsageError) as refused:
        refuse_overwriting_inputs({"OUT.h5": b}, {"IN.csv": b})
    assert refused.value.params == ()  # names that are no parameter stay as they are
    refuse_paths_inside({"out": tmp_path / "x.tar"}, "store s", [tmp_path / "objects"])
    with pytest.raises(UsageError):
        refuse_paths_inside({"out": tmp_path / "objects" / "ab" / "x"}, "store s", [tmp_path / "objects"])


def test_the_workflows_refuse_too(tmp_path):
    from phctl import workflows

    data = tmp_path / "d.h5"
    data.write_bytes(b"not even HDF5: never read")
    with pytest.raises(UsageError, match="out would overwrite the input data"):
        workflows.rollout("k", data, out=data, store=tmp_path / "store")
    assert data.read_bytes() == b"not even HDF5: never read"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["d.h5"]

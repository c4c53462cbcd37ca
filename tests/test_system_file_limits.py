"""Hostile system files (issue 42): the numbers in them, their size, nesting and keys, and the
options that size what simulate allocates.

Every refusal is one line on stderr with the documented exit code (3 for a file, 2 for an
option), no RuntimeWarning, no traceback, and nothing written: no output file, no store. The
limits are those docs/cli.md documents ("System files of named parts", "phctl simulate").
"""

import io
import json
import math
import shutil
import time
import tomllib
import zipfile

import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from phctl.errors import InvalidInputError, UsageError
from phctl.io.systemfile import (
    MAX_CONNECTIONS,
    MAX_FILE_BYTES,
    MAX_NAME,
    MAX_NESTING,
    MAX_SUBSYSTEMS,
    expand_repeats,
    nesting,
    read_parts_file,
    read_system_file,
)

SETTINGS = settings(deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
# MANY: the slow suite's, which CI runs whole: the same claims on 500 random documents and texts
# each (1,500 took one of them 221 s, the longest test of the suite; the FEW cases and their
# explicit examples run in the default suite).
FEW, MANY = settings(SETTINGS, max_examples=60), settings(SETTINGS, max_examples=500)

SMD = "spring-mass-damper:m=1,k=1.2,b=0.5"
PARTS = '[[part]]\nname = "a"\nspec = "{spec}"\nknown = true\n[[part]]\nname = "b"\nspec = "spring:k=2"\nknown = true\n'
CONNECT = '[[connect]]\na = "a.p"\nb = "b.dq"\ngain = {gain}\n'


def parts_file(gain="1.0", spec=SMD, extra=""):
    return PARTS.format(spec=spec) + CONNECT.format(gain=gain) + extra


def _one_line(err):
    assert err.endswith("\n"), err
    assert err.count("\n") == 1, err
    assert "Traceback" not in err
    assert "Warning" not in err


class Run:
    """The commands that read a system file, each with a fresh output and store under tmp_path."""

    def __init__(self, cli, tmp_path):
        self.cli, self.dir = cli, tmp_path
        self.out, self.store = tmp_path / "out.h5", tmp_path / "store"

    def fresh(self):
        """Remove what an earlier example wrote (hypothesis reuses the test's tmp_path)."""
        self.out.unlink(missing_ok=True)
        shutil.rmtree(self.store, ignore_errors=True)

    def write(self, text: str | bytes, name="s.toml"):
        path = self.dir / name
        path.write_bytes(text if isinstance(text, bytes) else text.encode())
        return path

    def simulate(self, spec, *args):
        return self.cli("simulate", self.out, "--spec", spec, "--trajectories", 2, "--steps", 5, *args)

    def compose(self, spec, *args):
        return self.cli("compose", "--spec", spec, "--store", self.store, *args)

    def refused(self, result, code=3, message=None):
        got, out, err = result
        assert got == code, err
        _one_line(err)
        if message is not None:
            assert message in err, err
        assert out == ""
        assert not self.out.exists()
        assert not self.store.exists()
        return err


@pytest.fixture
def run(cli, tmp_path):
    return Run(cli, tmp_path)


# ---- numbers: gains, parameters, coupling files ---------------------------------------------


@pytest.mark.parametrize(
    ("gain", "message"),
    [
        ("1e308", "gain of 1e+308, beyond float32's range"),
        ("1e39", "gain of 1e+39, beyond float32's range"),
        ("-1e39", "gain of -1e+39, beyond float32's range"),
        ("-3.5e38", "gain of -3.5e+38, beyond float32's range"),
        ("1e400", "gain of inf"),  # TOML reads it as inf
        ("inf", "gain of inf"),
        ("-inf", "gain of -inf"),
        ("nan", "gain of nan"),
        ("1" + "0" * 400, "gain of inf"),  # an integer beyond float64
        ("-" + "9" * 400, "gain of -inf"),
        ("true", "gain must be a number"),
        ('"1e39"', "gain must be a number"),
        ("[1.0]", "gain must be a number"),
    ],
)
def test_a_gain_beyond_the_compute_dtype_is_refused_where_it_is_read(run, gain, message):
    spec = run.write(parts_file(gain))
    err = run.refused(run.compose(spec), 3, message)
    if "range" in message:
        assert "--x64" in err  # the way out, as the flag
    run.refused(run.simulate(spec), 3, message)


def test_a_gain_beyond_float32_is_fine_in_float64(run):
    spec = run.write(parts_file("1e39"))
    code, out, err = run.compose(spec, "--x64")
    assert code == 0, err
    assert len(out.split()[-1]) == 64
    # simulate --x64 holds C in float64 too; a gain of 1e39 then blows the states up, which is
    # refused (exit 6), not written
    code, out, err = run.simulate(spec, "--x64")
    assert code == 6, err
    _one_line(err)
    assert "inf or NaN" in err
    assert not run.out.exists()
    code, out, err = run.compose(run.write(parts_file("1e309")), "--x64")  # beyond float64: inf
    assert code == 3
    assert "gain of inf" in err


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ("spring-mass-damper:m=1e308,k=1", "parameter m=1e+308 is beyond float32's range"),
        ("spring-mass-damper:m=1,k=-1e39", "needs k > 0"),
        ("spring-mass-damper:m=1,k=4e38", "parameter k=4e+38 is beyond float32's range"),
        ("spring-mass-damper:m=1e-50", "which is 0 in float32"),
        ("spring-mass-damper:m=1e999", "needs m > 0, got m=inf"),
        ("spring-mass-damper:m=" + "9" * 900, "needs m > 0, got m=inf"),  # 1e900 reads as inf
        ("duffing:k=1e300", "parameter k=1e+300 is beyond float32's range"),
    ],
)
def test_a_spec_parameter_beyond_the_compute_dtype_is_refused(run, spec, message):
    path = run.write(parts_file(spec=spec))
    run.refused(run.compose(path), 3, message)
    run.refused(run.simulate(path), 3, message)
    listed = run.write(f'[[subsystem]]\nspec = "{spec}"\nmodel = "m"\n', "list.toml")
    run.refused(run.simulate(listed), 3, message)
    run.refused(run.cli("simulate", run.out, "-s", spec), 3, message)


def test_a_spec_parameter_beyond_float32_simulates_under_x64(run):
    path = run.write('[[subsystem]]\nspec = "spring-mass-damper:m=1e300,k=1"\n')
    code, _, err = run.simulate(path, "--x64")
    assert code == 0, err
    assert run.out.exists()


def _npy_header(shape, descr="<f8") -> bytes:
    buf = io.BytesIO()
    np.lib.format.write_array_header_1_0(buf, {"descr": descr, "fortran_order": False, "shape": shape})
    return buf.getvalue()


def test_coupling_files_named_by_a_system_file_are_checked_before_they_are_read(run):
    listed = 'coupling = "{}"\n[[subsystem]]\nspec = "spring-mass-damper"\ncount = 2\n'
    C = np.zeros((4, 4))
    C[1, 2], C[2, 1] = 1e39, -1e39
    np.save(run.dir / "big.npy", C)
    err = run.refused(run.simulate(run.write(listed.format("big.npy"))), 3, "entry of 1e+39, beyond float32's range")
    assert "--x64" in err
    code, _, err = run.simulate(run.write(listed.format("big.npy")), "--x64")  # finite in float64, but it diverges
    assert code == 6, err
    assert not run.out.exists()
    # a header that promises 80 GB in a file of a few bytes allocates nothing
    (run.dir / "lie.npy").write_bytes(_npy_header((100_000, 100_000)) + bytes(64))
    run.refused(run.simulate(run.write(listed.format("lie.npy"))), 3, "promises 80,000,000,000 bytes")
    # an .npz member that promises 80 GB, and one of 600 MB of zeros compressed to 600 kB
    with zipfile.ZipFile(run.dir / "lie.npz", "w") as z:
        z.writestr("data.npy", _npy_header((10**10,)) + bytes(8))
    run.refused(run.simulate(run.write(listed.format("lie.npz"))), 3, "promises 80,000,000,000 bytes")
    count = 600_000_000  # int8 zeros: 4.8 GB as float64, compressed to under 1 MB
    with zipfile.ZipFile(run.dir / "bomb.npz", "w", compression=zipfile.ZIP_DEFLATED) as z:
        with z.open("data.npy", "w", force_zip64=True) as f:
            f.write(_npy_header((count,), "|i1"))
            for _ in range(count // 2**24):
                f.write(bytes(2**24))
            f.write(bytes(count % 2**24))
    assert (run.dir / "bomb.npz").stat().st_size < 2**21
    run.refused(run.simulate(run.write(listed.format("bomb.npz"))), 3, "a matrix file holds at most 4 GiB")
    # csr with an indptr that would repeat an index 10^12 times
    np.savez(
        run.dir / "csr.npz",
        format=np.array(b"csr"),
        shape=np.array([4, 4]),
        data=np.ones(1),
        indices=np.zeros(1, np.int32),
        indptr=np.array([0, 10**12, 1, 1, 1]),
    )
    run.refused(run.simulate(run.write(listed.format("csr.npz"))), 3, "indptr")


def test_non_finite_simulated_states_are_never_written(run):
    code, _, err = run.cli("simulate", run.out, "-s", "spring-mass-damper:m=1e-30,k=1e30", "--steps", "20")
    assert code == 6, err
    _one_line(err)
    assert not run.out.exists()


# ---- size and nesting ----------------------------------------------------------------------


@pytest.mark.parametrize(
    "text",
    [
        "a = " + "[" * 5000 + "]" * 5000,  # arrays (a RecursionError in tomllib)
        "a = " + "{b = " * 5000 + "1" + "}" * 5000,  # inline tables
        "a = [" + "{b = [" * 2000 + "]}" * 2000 + "]",  # both
        "[" + ".".join(["a"] * 5000) + "]\n",  # a table header's dotted key
        ".".join(["a"] * 100_000) + " = 1\n",  # a dotted key (quadratic in tomllib: gigabytes)
        'a.b = 1\n"x" = [\n' + "[\n" * 17 + "]\n" * 17 + "]\n",  # over lines
        "[[part]]\n" + "x." * 17 + "y = 1\n",
    ],
)
def test_deep_nesting_is_refused_before_parsing(run, text):
    spec = run.write(text)
    start = time.perf_counter()
    run.refused(run.simulate(spec), 3, f"nest more than {MAX_NESTING} levels")
    run.refused(run.compose(spec), 3, f"nest more than {MAX_NESTING} levels")
    assert time.perf_counter() - start < 5


def test_nesting_at_the_limit_is_read_and_refused_for_what_it_holds(run):
    spec = run.write("a = " + "[" * MAX_NESTING + "]" * MAX_NESTING + "\n")
    run.refused(run.simulate(spec), 3, "unknown key 'a' at the top level")


def test_a_file_over_the_size_limit_is_refused_unread(run):
    spec = run.write(parts_file() + "#" * MAX_FILE_BYTES + "\n")
    run.refused(run.simulate(spec), 3, "at most 4 MiB")
    run.refused(run.compose(spec), 3, "at most 4 MiB")
    spec = run.write(b'[[subsystem]]\nspec = "spring\xff"\n')
    run.refused(run.simulate(spec), 3, "not UTF-8")


@pytest.mark.parametrize(
    ("table", "message"),
    [
        ("count = 1000000000", "its counts give 1,000,000,000 subsystems; a system file has at most 10,000"),
        ("count = 9223372036854775807", "at most 10,000"),
        ("count = " + "9" * 5000, "not valid TOML"),  # Python converts no integer of 4,300 digits
        ("count = 10001", "at most 10,000"),
        ("count = true", "has count True"),
        ("count = 2.0", "has count 2.0"),
        ("count = -1", "has count -1"),
        ('count = 5000\n[[subsystem]]\nspec = "spring-mass-damper"\nmodel = "m"\ncount = 5001', "10,001 subsystems"),
    ],
)
def test_counts_are_bounded_before_anything_is_allocated(run, table, message):
    spec = run.write(f'coupling = "chain"\n[[subsystem]]\nspec = "spring-mass-damper"\nmodel = "m"\n{table}\n')
    start = time.perf_counter()
    run.refused(run.simulate(spec), 3, message)
    run.refused(run.compose(spec), 3, message)
    assert time.perf_counter() - start < 5


def test_repeat_counts_are_bounded_from_a_file_exit_3_and_from_an_option_exit_2(run):
    spec = run.write('coupling = "chain"\n[[subsystem]]\nspec = "2*spring-mass-damper"\ncount = 5001\n')
    run.refused(run.simulate(spec), 3, "counts and N*SPEC repeats give 10,002 subsystems")
    for option in ("20000*spring-mass-damper", "9" * 5000 + "*spring-mass-damper", " 10001 *spring"):
        run.refused(run.cli("simulate", run.out, "-s", option, "--coupling", "C.npz"), 2, "--subsystem: ")
    args = ["-s", "5000*spring-mass-damper", "-s", "5001*spring-mass-damper", "--coupling", "C.npz"]
    run.refused(run.cli("simulate", run.out, *args), 2, "10,001 in all")
    with pytest.raises(UsageError):
        expand_repeats(["10001*spring"])
    with pytest.raises(InvalidInputError, match="s.toml"):
        expand_repeats(["10001*spring"], run.dir / "s.toml")
    assert expand_repeats(["2*spring", "²*spring"]) == ["spring", "spring", "²*spring"]  # only ASCII digits repeat


def test_too_many_tables_are_refused(run):
    part = '[[part]]\nname = "p{}"\nspec = "spring"\nknown = true\n'
    spec = run.write("".join(part.format(i) for i in range(MAX_SUBSYSTEMS + 1)))
    run.refused(run.compose(spec), 3, "10,001 [[part]] tables; a system file has at most 10,000 parts")
    spec = run.write(parts_file() + "[[connect]]\n" * MAX_CONNECTIONS)
    run.refused(run.compose(spec), 3, "100,001 [[connect]] tables; a system file has at most 100,000 connections")
    spec = run.write('[[subsystem]]\nspec = "spring"\n' * (MAX_SUBSYSTEMS + 1))
    run.refused(run.simulate(spec), 3, "10,001 [[subsystem]] tables")


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (
            PARTS.replace('name = "a"', 'name = "' + "a" * (MAX_NAME + 1) + '"'),
            "its name has 65 characters; at most 64",
        ),
        (parts_file(spec="spring:k=1" + ",k=1" * 400), "spec has 1,610 characters; at most 1,000"),
        (parts_file().replace('a = "a.p"', 'a = "' + "a" * 200 + '.p"'), "a has 202 characters; at most 129"),
        ('[[subsystem]]\nspec = "' + "x" * 5000 + '"\n', "spec has 5,000 characters"),
        ('coupling = "' + "c" * 2000 + '.npy"\n[[subsystem]]\nspec = "spring"\ncount = 2\n', "its path has 2,004"),
    ],
)
def test_long_names_and_strings_are_refused(run, text, message):
    run.refused(run.simulate(run.write(text)), 3, message)


# ---- unknown keys ----------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("text", "message"),
    [
        (
            parts_file(extra="colour = 1\n").replace("[[part]]", "colour = 1\n[[part]]", 1),
            "unknown key 'colour' at the top",
        ),
        ('subsystems = 1\n[[subsystem]]\nspec = "spring"\n', "unknown key 'subsystems' at the top level"),
        ("", "needs at least one [[subsystem]] table"),
        ('[[subsystem]]\nspec = "spring"\ncuont = 2\n', "unknown key 'cuont' in [[subsystem]] number 1"),
        (
            '[[subsystem]]\nspce = "spring"\n',
            "unknown key 'spce' in [[subsystem]] number 1; the keys are spec, model, count",
        ),
        (
            parts_file().replace("gain = 1.0", "gian = 1.0"),
            "unknown key 'gian' in [[connect]] number 1; the keys are a, b, gain",
        ),
        (
            parts_file().replace("known = true\n", "known = true\nmass = 1\n", 1),
            "unknown key 'mass' (a part has name, spec, model, known)",
        ),
        (parts_file().replace("[[part]]", "[part.x]\ny = 1\n[[part]]", 1), "not valid TOML"),
        (parts_file(extra='connect = "x"\n'), "unknown key 'connect' in [[connect]] number 1"),  # inside the table
        ('part = "x"\n', "part must be [[part]] tables"),
        ("part = []\nconnect = 5\n", "connect must be [[connect]] tables"),
        ('"' + "k" * 10_000 + '" = 1\n', "unknown key 'kkkkkkkkkkkkkkkkkkkkkkkkkkkkkkkkkkk...'"),
    ],
)
def test_unknown_keys_are_refused_at_every_level(run, text, message):
    spec = run.write(text)
    run.refused(run.simulate(spec), 3, message)
    run.refused(run.compose(spec), 3, message)


# ---- options that size an allocation --------------------------------------------------------


@pytest.mark.parametrize(
    "args",
    [
        ("--steps", "1000000000"),
        ("--trajectories", "100000000"),
        ("--steps", "10000000000000"),
        ("--trajectories", "1000", "--steps", "300000"),  # 2.4 GB of states of even one coordinate
    ],
)
def test_simulate_options_are_bounded_by_the_memory_they_take(run, args):
    err = run.refused(run.cli("simulate", run.out, "-s", SMD, *args), 2, "simulate writes at most 2 GiB")
    assert "--trajectories x --steps" in err


def test_the_memory_bound_counts_the_system_a_file_gives(run):
    spec = run.write('coupling = "chain"\n[[subsystem]]\nspec = "spring-mass-damper"\ncount = 5000\n')
    err = run.refused(run.cli("simulate", run.out, "--spec", spec, "--steps", "300"), 2, "10000-dimensional system")
    assert "3.36 GiB" in err  # 100 x 301 x 10,000 states and 100 x 300 x 5,000 controls, float64
    err = run.refused(
        run.cli("simulate", run.out, "-s", SMD, "--steps", "200000", "--trajectories", "1000", "--noise", "0.1"), 2
    )
    assert "2.98 GiB" in err  # with noise, the clean states are written too


def test_chain_coupling_is_bounded(run):
    run.refused(run.cli("chain-coupling", "100000", run.dir / "C.npz"), 2, "a system has at most 10,000")
    run.refused(run.cli("chain-coupling", "9000", run.dir / "C.npy"), 2, "write it sparse, as .npz")
    assert not (run.dir / "C.npz").exists()
    assert not (run.dir / "C.npy").exists()
    code, _, err = run.cli("chain-coupling", "9000", run.dir / "C.npz")
    assert code == 0, err


# ---- the parser, property-based --------------------------------------------------------------


def toml_value(v) -> str:
    """TOML text of a value (inline arrays and tables for containers)."""
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return "nan" if math.isnan(v) else ("inf" if v == math.inf else "-inf" if v == -math.inf else repr(v))
    if isinstance(v, int):
        return str(v)
    if isinstance(v, str):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(toml_value(x) for x in v) + "]"
    return "{" + ", ".join(f"{json.dumps(k)} = {toml_value(x)}" for k, x in v.items()) + "}"


def toml_document(doc: dict) -> str:
    """TOML text of a document: scalars and containers inline, lists of tables as [[name]]."""
    head, tail = [], []
    for k, v in doc.items():
        if isinstance(v, list) and v and all(isinstance(t, dict) for t in v):
            for t in v:
                tail.append(f"[[{json.dumps(k)}]]")
                tail.extend(f"{json.dumps(a)} = {toml_value(b)}" for a, b in t.items())
        else:
            head.append(f"{json.dumps(k)} = {toml_value(v)}")
    return "\n".join(head + tail) + "\n"


def depth(v) -> int:
    if isinstance(v, dict):
        return max((1 + depth(x) for x in v.values()), default=1)
    if isinstance(v, list):
        return max((1 + depth(x) for x in v), default=1)
    return 0


numbers = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.sampled_from([1.0, -1.0, 0.5, 1e38, 3.5e38, 1e39, -1e39, 1e308, 1e-50, 1e-320]),
    st.integers(-(10**20), 10**20),
    st.sampled_from([0, 1, 2, 10_000, 10_001, 10**9, 2**63 - 1, 10**400]),
)
words = st.one_of(
    st.sampled_from(["a", "b", "a.p", "b.dq", "a.dq", "fit", "chain", "spring", SMD, "spring:k=1e39", "x" * 80]),
    st.text(max_size=12),
)
keys = st.sampled_from(["name", "spec", "model", "known", "a", "b", "gain", "count", "coupling", "part", "x", "Spec"])
scalars = st.one_of(numbers, words, st.booleans())
values = st.recursive(
    scalars, lambda inner: st.lists(inner, max_size=3) | st.dictionaries(keys, inner, max_size=3), max_leaves=8
)


@st.composite
def part_tables(draw):
    table = {"name": draw(st.sampled_from(["a", "b"])), "spec": draw(st.sampled_from([SMD, "spring:k=2"]))}
    table["known"] = True
    for k in draw(st.lists(keys, max_size=2)):
        table[k] = draw(values)
    return table


@st.composite
def documents(draw):
    """A system file's document: of parts, or of subsystems, each table perhaps damaged."""
    if draw(st.booleans()):
        doc = {"part": draw(st.lists(part_tables(), min_size=0, max_size=3))}
        connect = [{"a": "a.p", "b": "b.dq", "gain": draw(numbers | words)} for _ in range(draw(st.integers(0, 2)))]
        for t in connect:
            for k in draw(st.lists(keys, max_size=1)):
                t[k] = draw(values)
        doc["connect"] = connect
    else:
        subsystems = []
        for _ in range(draw(st.integers(0, 3))):
            t = {"spec": draw(st.sampled_from([SMD, "spring", "3*spring", "20000*spring", "spring:k=1e39"]))}
            t["count"] = draw(numbers)
            subsystems.append(t)
        doc = {"subsystem": subsystems, "coupling": draw(st.sampled_from(["chain", "C.npy", 1, "chain"]))}
    for k in draw(st.lists(keys, max_size=2)):
        doc[k] = draw(values)
    return doc


def _check_accepted(path, doc):
    """What the parser accepted meets every documented limit, checked from the document."""
    if "part" in doc:
        description = read_parts_file(path)
        assert set(doc) <= {"part", "connect"}
        for t in doc["part"]:
            assert set(t) <= {"name", "spec", "model", "known"}
            assert len(t["name"]) <= MAX_NAME
        for c, t in zip(description.wiring.connections, doc.get("connect", [])):
            assert set(t) <= {"a", "b", "gain"}
            assert c.gain is None or abs(c.gain) <= float(np.finfo(np.float32).max)
    else:
        description = read_system_file(path, "spec")
        assert set(doc) <= {"subsystem", "coupling"}
        assert 1 <= len(description.items) <= MAX_SUBSYSTEMS
        for t in doc["subsystem"]:
            assert set(t) <= {"spec", "model", "count"}
            assert type(t.get("count", 1)) is int


def _documents_property(run, doc):
    run.fresh()
    path = run.write(toml_document(doc))
    try:
        _check_accepted(path, doc)
        return  # a valid file, as far as reading goes: simulating and composing it are other tests' work
    except InvalidInputError as e:
        assert "\n" not in str(e)
    run.refused(run.simulate(path), 3)
    code, out, err = run.compose(path)
    # a file of subsystems whose specs are wrong may still list models, which this store lacks
    run.refused((code, out, err), 4 if code == 4 and "part" not in doc else 3)


@FEW
@given(doc=documents())
@example(doc={"subsystem": [{"spec": SMD, "count": 10**9}], "coupling": "chain"})
@example(
    doc={"part": [{"name": "a", "spec": SMD, "known": True}], "connect": [{"a": "a.p", "b": "b.dq", "gain": 1e39}]}
)
def test_system_documents_are_accepted_within_the_limits_or_refused_in_one_line(run, doc):
    _documents_property(run, doc)


@pytest.mark.slow
@MANY
@given(doc=documents())
def test_system_documents_many(run, doc):
    _documents_property(run, doc)


hostile_pieces = st.sampled_from(
    [
        "[", "]", "[[", "]]", "{", "}", "=", ".", ",", '"', "'", '"""', "\'\'\'", "#", "\n", "\r\n", "\\", "\x00",
        "\x7f", "\u00e9", "a.b.c", "1e39", "1e400", "-inf", "nan", "9" * 5000, "0x" + "f" * 50, "count = 10000000",
        "[[part]]", "[[subsystem]]", "[[connect]]", 'spec = "spring"', "gain = 1e308", "known = true",
        "[" * 40, "]" * 40, "a." * 40 + "b = 1", "{a = " * 30 + "1" + "}" * 30,
    ]
)  # fmt: skip


@st.composite
def hostile_texts(draw):
    base = draw(st.sampled_from([parts_file(), 'coupling = "chain"\n[[subsystem]]\nspec = "spring"\ncount = 3\n', ""]))
    for _ in range(draw(st.integers(0, 6))):
        at = draw(st.integers(0, len(base)))
        base = base[:at] + draw(hostile_pieces | st.text(max_size=8)) + base[at:]
    return base


def _hostile_property(run, text):
    run.fresh()
    path = run.write(text.encode("utf-8", "surrogatepass"))
    for code, out, err in (run.simulate(path), run.compose(path)):
        if code == 0:  # the text is still a valid system file: then it must meet the limits
            _check_accepted(path, tomllib.loads(text))
            return
        assert code in (3, 4, 6), err
        run.refused((code, out, err), code)


@FEW
@given(text=hostile_texts())
@example(text="a = " + "[" * 600 + "]" * 600)
@example(text='a = """x""""\n' + "b." * 60 + "c = 1\n")
@example(text="[[part]]\n" + "x = [\n" * 17 + "]\n" * 17)
def test_hostile_text_is_never_a_traceback_and_never_writes(run, text):
    _hostile_property(run, text)


@pytest.mark.slow
@MANY
@given(text=hostile_texts())
def test_hostile_text_many(run, text):
    _hostile_property(run, text)


@FEW
@given(doc=st.dictionaries(st.sampled_from(["a", "b", "c"]), values, max_size=3))
def test_nesting_counts_what_tomllib_builds(doc):
    text = toml_document(doc)
    try:
        parsed = tomllib.loads(text)
    except tomllib.TOMLDecodeError:  # a string TOML does not take (a surrogate, DEL): not the point here
        return
    assert nesting(text, limit=10**6) == max((depth(v) for v in parsed.values()), default=0)

"""Property-based tests of the file parsers a user's files reach: CSV (import-csv), bundles
(store import) and the HDF5 attributes phctl records.

Each input is built from a known-good one and then, or not, damaged in one of the ways
real files are damaged. A good input must be accepted and read back exactly; a damaged
one must be refused with the documented code and one line on stderr, and nothing may be
written (no output file, no temporary, no store object or name). No input may end in a
traceback (exit 1). The default run keeps the examples few; ``-m slow`` runs many more.
"""

import csv
import io
import json
import os
import tarfile

import h5py
import numpy as np
import pytest
from helpers.models import make_model
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from phctl.errors import InvalidInputError
from phctl.io.hdf5 import read_trajectories
from phctl.io.models import encode_composite, encode_phnn
from phctl.io.store import Store
from phctl.systems import chain_coupling

SETTINGS = settings(deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
FEW, MANY = settings(SETTINGS, max_examples=40), settings(SETTINGS, max_examples=400)


def _files(directory):
    """Every entry under a directory (hidden temporaries included), with its bytes."""
    return {
        p.relative_to(directory).as_posix(): (p.read_bytes() if p.is_file() and not p.is_symlink() else None)
        for p in sorted(directory.rglob("*"))
        if p.name != "lock"
    }


def _one_line(err):
    assert err.endswith("\n")
    assert err.count("\n") == 1, err


# ---- CSV -------------------------------------------------------------------------------------

finite = st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False)
# (a name with a comma cannot be given to --states, which takes comma-separated names)
column_names = st.sampled_from(["t", "q", "p", "u", "id", "theta 1", "ω", 'say "hi"', " padded "])
CSV_DAMAGE = [
    "not a number",
    "non-finite",
    "too large for float64",
    "cells missing",
    "time repeats",
    "time goes back",
    "one sample",
    "missing column",
    "empty file",
    "header only",
    "invalid utf-8",
]


@st.composite
def csv_files(draw):
    """(the CSV's bytes, its columns, the damage or None, the trajectories' expected states)."""
    names = draw(st.lists(column_names, min_size=4, max_size=4, unique=True))
    time, q, p, ident = names
    n_traj = draw(st.integers(1, 3))
    lengths = [draw(st.integers(2, 6)) for _ in range(n_traj)]
    rows, expected = [], []
    for k, L in enumerate(lengths):
        t = np.cumsum([draw(st.floats(1e-3, 10.0)) for _ in range(L)])
        states = [[draw(finite), draw(finite)] for _ in range(L)]
        expected.append(np.array(states))
        rows += [[repr(float(t[i])), repr(s[0]), repr(s[1]), f"traj{k}"] for i, s in enumerate(states)]
    if draw(st.booleans()):  # trajectories' rows interleaved (round robin), each in time order
        groups = [[r for r in rows if r[3] == f"traj{k}"] for k in range(n_traj)]
        rows = [g[i] for i in range(max(lengths)) for g in groups if i < len(g)]
    damage = draw(st.none() | st.sampled_from(CSV_DAMAGE))
    _damage_rows(draw, rows, damage)
    buf = io.StringIO()
    writer = csv.writer(buf, lineterminator=draw(st.sampled_from(["\n", "\r\n"])))
    writer.writerow(names)
    writer.writerows(rows)
    text = _damage_text(buf.getvalue().encode(), damage)
    return text, (time.strip(), q.strip(), p.strip(), ident.strip()), damage, expected


def _damage_rows(draw, rows, damage):
    at = draw(st.integers(0, len(rows) - 1))
    col = draw(st.integers(0, 2))
    if damage == "not a number":
        rows[at][col] = draw(st.sampled_from(["abc", "", " ", "1,5", "0x10", "1e", "--1", "é", "1\x00"]))
    elif damage == "non-finite":
        rows[at][col] = draw(st.sampled_from(["nan", "inf", "-inf", "NaN", "Infinity"]))
    elif damage == "too large for float64":
        rows[at][col] = "1e400"
    elif damage == "cells missing":
        rows[at] = rows[at][: draw(st.integers(1, 3))]
    elif damage in ("time repeats", "time goes back"):
        i, j = [k for k, r in enumerate(rows) if r[3] == rows[at][3]][:2]
        rows[j][0] = rows[i][0] if damage == "time repeats" else repr(float(rows[i][0]) - 1.0)
    elif damage == "one sample":
        rows.append([repr(1.0), "0", "0", "lonely"])


def _damage_text(text: bytes, damage):
    header, _, body = text.partition(b"\n")
    if damage == "missing column":  # the header's state column q renamed
        cells = next(csv.reader([header.decode()]))
        cells[1] = "renamed"
        out = io.StringIO()
        csv.writer(out, lineterminator="").writerow(cells)
        return out.getvalue().encode() + b"\n" + body
    if damage == "empty file":
        return b""
    if damage == "header only":
        return header + b"\n"
    if damage == "invalid utf-8":
        return text + b"\xff\xfe\xfa,1,2,traj0\n"
    return text


def _import(cli, tmp_path, case):
    text, (time, q, p, ident), damage, expected = case
    src = tmp_path / "in.csv"
    src.write_bytes(text)
    out = tmp_path / "out.h5"
    before = _files(tmp_path)
    code, stdout, err = cli("import-csv", src, out, "--time", time, "--states", f"{q},{p}", "--trajectory", ident)
    return code, err, before, out, damage, expected


def _check_import(cli, tmp_path, case):
    code, err, before, out, damage, expected = _import(cli, tmp_path, case)
    if damage is None:
        assert code == 0, err
        data = read_trajectories(out)
        for k, states in enumerate(expected):
            assert np.array_equal(data.states[k, : len(states)], states)  # read back exactly
        out.unlink()
    else:
        assert code == 3, (damage, err)
        _one_line(err)
    assert _files(tmp_path) == before  # nothing left behind: no output, no temporary


@FEW
@given(case=csv_files())
def test_import_csv_accepts_good_files_exactly_and_refuses_damaged_ones(cli, tmp_path_factory, case):
    _check_import(cli, tmp_path_factory.mktemp("csv"), case)


@pytest.mark.slow
@MANY
@given(case=csv_files())
def test_import_csv_many(cli, tmp_path_factory, case):
    _check_import(cli, tmp_path_factory.mktemp("csv"), case)


@FEW
@given(blob=st.binary(max_size=400))
def test_import_csv_of_random_bytes_never_crashes(cli, tmp_path_factory, blob):
    tmp_path = tmp_path_factory.mktemp("csv")
    src = tmp_path / "in.csv"
    src.write_bytes(b"t,q,p\n" + blob)
    before = _files(tmp_path)
    code, _, err = cli("import-csv", src, tmp_path / "out.h5", "--time", "t", "--states", "q,p")
    assert code in (0, 3), err
    if code == 3:
        _one_line(err)
        assert _files(tmp_path) == before


# ---- bundles ---------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def bundle(tmp_path_factory):
    """A good bundle of a named composite and its two submodels, and the store it came from."""
    from phctl.cli import main

    d = tmp_path_factory.mktemp("bundle")
    st_ = Store(d / "store")
    a, b = (st_.put(encode_phnn(make_model(i), {})) for i in (0, 1))
    st_.set_ref("pair", st_.put(encode_composite([a, b], chain_coupling(2), {})))
    assert main(["store", "export", "pair", "--out", str(d / "good.tar"), "--store", str(st_.root)]) == 0
    return (d / "good.tar").read_bytes()


def _members(data):
    with tarfile.open(fileobj=io.BytesIO(data)) as tar:
        return [(m, tar.extractfile(m).read() if m.isfile() else b"") for m in tar.getmembers()]  # type: ignore[union-attr]


def _tar(members):
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w", format=tarfile.PAX_FORMAT) as tar:
        for info, body in members:
            info = tarfile.TarInfo(info.name) if isinstance(info, tarfile.TarInfo) and info.isfile() else info
            if info.isfile():
                info.size = len(body)
            tar.addfile(info, io.BytesIO(body) if info.isfile() else None)
    return buf.getvalue()


json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**70), 2**70) | st.floats() | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=6), inner, max_size=3),
    max_leaves=8,
)
BUNDLE_DAMAGE = [
    "random bytes",
    "truncated",
    "flipped byte",
    "manifest replaced",
    "manifest field replaced",
    "object dropped",
    "hostile member",
]


@st.composite
def bundles(draw, good: bytes):
    """(a bundle's bytes, the damage done to the good one, or None)."""
    damage = draw(st.none() | st.sampled_from(BUNDLE_DAMAGE))
    members = _members(good)
    if damage is None:
        return good, None
    if damage == "random bytes":
        return draw(st.binary(max_size=2000)), damage
    if damage == "truncated":
        cut = draw(st.integers(0, len(good) - 1))
        with tarfile.open(fileobj=io.BytesIO(good)) as tar:
            end = max(m.offset_data + m.size for m in tar.getmembers())
        return good[:cut], damage if cut < end else "only the end-of-archive padding cut"  # nothing lost
    if damage == "flipped byte":
        objects = [i for i, (m, _) in enumerate(members) if m.name.startswith("objects/")]
        i = draw(st.sampled_from(objects))
        body = bytearray(members[i][1])
        body[draw(st.integers(0, len(body) - 1))] ^= 1 << draw(st.integers(0, 7))
        members[i] = (members[i][0], bytes(body))
        return _tar(members), damage
    manifest = json.loads(members[0][1])
    if damage == "manifest replaced":
        members[0] = (members[0][0], json.dumps(draw(json_values)).encode())
        return _tar(members), damage
    if damage == "manifest field replaced":
        field = draw(st.sampled_from(["format", "format_version", "objects", "names"]))
        value = draw(json_values)
        if field == "format_version" and isinstance(value, (int, float)) and not isinstance(value, bool):
            value = str(value)  # a number is a version (newer: exit 7); its text is not
        manifest[field] = value
        members[0] = (members[0][0], json.dumps(manifest).encode())
        return _tar(members), "names emptied" if field == "names" and value == {} else damage
    if damage == "object dropped":
        objects = [i for i, (m, _) in enumerate(members) if m.name.startswith("objects/")]
        del members[draw(st.sampled_from(objects))]
        return _tar(members), damage
    # a hostile extra member: a link out of the store, a path that climbs, a device; the objects stay
    kind = draw(st.sampled_from(["symlink", "hardlink", "climb", "absolute", "fifo", "dir"]))
    name = {"climb": "objects/../../../escaped", "absolute": "/tmp/escaped"}.get(kind, "objects/ff/" + "f" * 62)
    info = tarfile.TarInfo(name)
    info.type = {
        "symlink": tarfile.SYMTYPE,
        "hardlink": tarfile.LNKTYPE,
        "fifo": tarfile.FIFOTYPE,
        "dir": tarfile.DIRTYPE,
    }.get(kind, tarfile.REGTYPE)
    info.linkname = "/etc/passwd"
    members.insert(draw(st.integers(0, len(members))), (info, b"escaped"))
    # the manifest lists the hostile member as an object too, or not
    if kind in ("symlink", "hardlink", "fifo", "dir") and draw(st.booleans()):
        manifest["objects"].append("ff" + "f" * 62)
        members[[m.name for m, _ in members].index("phctl-bundle.json")] = (
            members[0][0],
            json.dumps(manifest).encode(),
        )
        return _tar(members), "listed hostile member"
    return _tar(members), "unlisted hostile member"


def _check_bundle(cli, tmp_path, data, damage):
    target = Store(tmp_path / "target")
    keep = target.put(encode_phnn(make_model(7), {}))
    target.set_ref("mine", keep)
    path = tmp_path / "b.tar"
    path.write_bytes(data)
    before_store, before_dir = _files(target.root), _files(tmp_path)
    code, out, err = cli("store", "import", path, "--store", target.root)
    assert code != 1, err  # never an internal error
    assert not (tmp_path.parent / "escaped").exists()
    assert not os.path.lexists("/tmp/escaped")
    if damage in (
        None,
        "unlisted hostile member",
        "names emptied",
        "only the end-of-archive padding cut",
    ):  # the objects are all there and intact
        assert code == 0, (damage, err)
        assert sorted(target.refs()) == ["mine"] + ([] if damage == "names emptied" else ["pair"])
        assert target.verify() == []
        return
    assert code in (3, 7), (damage, err)
    _one_line(err)
    assert out == ""
    assert _files(target.root) == before_store  # the store as it was
    assert _files(tmp_path) == before_dir


@FEW
@given(data=st.data())
def test_store_import_accepts_good_bundles_and_refuses_damaged_ones(cli, tmp_path_factory, bundle, data):
    blob, damage = data.draw(bundles(bundle))
    _check_bundle(cli, tmp_path_factory.mktemp("imp"), blob, damage)


@pytest.mark.slow
@MANY
@given(data=st.data())
def test_store_import_many(cli, tmp_path_factory, bundle, data):
    blob, damage = data.draw(bundles(bundle))
    _check_bundle(cli, tmp_path_factory.mktemp("imp"), blob, damage)


# ---- HDF5 attributes -------------------------------------------------------------------------

attribute_values = st.one_of(
    st.integers(-(2**40), 2**40),
    st.floats(),
    st.text(max_size=10).filter(lambda t: "\x00" not in t),  # (HDF5 strings end at a NUL)
    st.binary(max_size=10).filter(lambda b: b"\x00" not in b),
    st.lists(st.integers(-3, 10), max_size=4).map(lambda v: np.asarray(v, np.int64)),
    st.lists(st.floats(), max_size=3).map(lambda v: np.asarray(v, np.float64)),
    json_values.map(json.dumps),
)
ATTRIBUTES = ["seed", "subsystem_state_dims", "noise_std", "velocities", "coordinates", "system"]


def _attribute_ok(key, value, n):
    """Whether phctl should accept ``value`` as attribute ``key`` of a file of ``n`` coordinates."""
    arr = np.asarray(value)
    integers = arr.dtype.kind in "iu"
    if key == "seed":
        return integers and arr.ndim == 0
    if key == "velocities":  # the indices of the coordinates converted to velocities
        return integers and arr.ndim <= 1 and bool(np.all((arr >= 0) & (arr < n)))
    if key == "subsystem_state_dims":
        return integers and arr.ndim == 1 and arr.size >= 1 and bool(np.all(arr >= 1)) and arr.sum() == n
    if key == "noise_std":
        return arr.dtype.kind in "iuf" and arr.size in (1, n) and bool(np.all(np.isfinite(arr) & (arr >= 0)))
    try:
        decoded = json.loads(value)
    except (TypeError, ValueError):
        return False
    if key == "coordinates":
        return isinstance(decoded, list) and len(decoded) == n and all(isinstance(c, str) for c in decoded)
    return isinstance(decoded, dict)  # system


def _check_attribute(tmp_path, key, value):
    path = tmp_path / "f.h5"
    with h5py.File(path, "w") as f:
        f["states"] = np.zeros((2, 4, 2))
        f.attrs["dt"] = 0.1
        f.attrs[key] = value
    try:
        data = read_trajectories(path)
    except InvalidInputError as e:
        assert "\n" not in str(e)
        assert key in str(e)
        assert not _attribute_ok(key, value, 2), (key, value, e)
        return
    assert _attribute_ok(key, value, 2), (key, value, data.meta)
    assert data.dt == 0.1


@FEW
@given(key=st.sampled_from(ATTRIBUTES), value=attribute_values)
def test_recorded_attributes_are_checked_where_they_are_read(tmp_path_factory, key, value):
    _check_attribute(tmp_path_factory.mktemp("h5"), key, value)


@pytest.mark.slow
@MANY
@given(key=st.sampled_from(ATTRIBUTES), value=attribute_values)
def test_recorded_attributes_many(tmp_path_factory, key, value):
    _check_attribute(tmp_path_factory.mktemp("h5"), key, value)


HOLE = 8**11 - 1  # the largest size 11 octal digits hold


def test_a_sparse_member_cannot_expand_past_the_bundle(cli, bundle, tmp_path):
    """A GNU sparse member declares a size its few stored bytes expand to: refused, not read."""
    members = _members(bundle)
    info = tarfile.TarInfo("objects/ee/" + "e" * 62)
    info.type, info.size = tarfile.GNUTYPE_SPARSE, 0  # no bytes stored
    header = bytearray(info.tobuf(tarfile.GNU_FORMAT))
    header[483:495] = b"%011o\0" % HOLE  # the old GNU header's realsize: 8 GiB, all of it a hole
    header[148:156] = b" " * 8
    header[148:156] = b"%06o\0 " % sum(header[:512])  # the header's checksum again
    raw = bytearray(_tar(members))
    with tarfile.open(fileobj=io.BytesIO(bytes(raw))) as tar:
        end = max(m.offset_data + m.size for m in tar.getmembers())
    end += -end % tarfile.BLOCKSIZE
    raw[end:end] = header  # after the last member, before the end-of-archive blocks
    with tarfile.open(fileobj=io.BytesIO(bytes(raw))) as tar:
        assert tar.getmember(info.name).issparse()  # the archive does hold it
        assert tar.getmember(info.name).size == HOLE
    path = tmp_path / "sparse.tar"
    path.write_bytes(bytes(raw))
    target = tmp_path / "target"
    code, _, err = cli("store", "import", path, "--store", target)
    assert code == 3, err
    _one_line(err)
    assert not (target / "objects").exists()

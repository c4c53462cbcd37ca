"""Names and bundles through the CLI: store name / unname / export / import.

A bundle moves models between stores (machines, CI jobs): what is imported must be
the same objects, and a bad bundle must leave the store as it was.
"""

import io
import json
import shutil
import tarfile

import numpy as np
import pytest


@pytest.fixture
def store_with_pair(cli, small_data, tmp_path):
    """A copy of the shared store with a composite of m1 and m2 named pair (a C no other test uses)."""
    store = tmp_path / "store"
    shutil.copytree(small_data["store"], store)
    np.save(tmp_path / "C_half.npy", 0.5 * small_data["C"])
    code, out, err = cli(
        "compose", "m1", "m2", "--coupling", tmp_path / "C_half.npy", "--name", "pair", "--store", store
    )
    assert code == 0, err
    return store, out.strip().splitlines()[-1]


def _listing(store):
    """Every file of a store but its lock, with its bytes."""
    return {
        p.relative_to(store).as_posix(): p.read_bytes()
        for p in sorted(store.rglob("*"))
        if p.is_file() and p.name != "lock"
    }


def test_name_and_unname(cli, store_with_pair):
    store, pair = store_with_pair
    code, out, err = cli("store", "name", pair[:10], "release", "--store", store)
    assert code == 0
    assert out.strip() == pair
    code, out, err = cli("store", "name", "m1", "release", "--store", store)  # an existing name moves
    assert code == 0
    assert "moved name release" in err
    code, out, _ = cli("store", "show", "release", "--store", store)
    assert json.loads(out)["kind"] == "phnn"
    assert cli("store", "name", "m1", "../x", "--store", store)[0] == 3
    before = _listing(store)
    code, _, err = cli("store", "unname", "release", "nosuch", "--store", store)  # all or nothing
    assert code == 4
    assert "nosuch" in err
    assert _listing(store) == before
    assert cli("store", "unname", "pair", "release", "--store", store)[0] == 0
    code, out, _ = cli("store", "gc", "--store", store)  # nothing names the composite now
    assert code == 0
    assert pair in out.split()
    assert cli("store", "show", "m1", "--store", store)[0] == 0


def test_export_import_round_trip(cli, store_with_pair, small_data, tmp_path):
    store, pair = store_with_pair
    bundle = tmp_path / "pair.tar"
    code, out, err = cli("store", "export", "pair", "--out", bundle, "--store", store)
    assert code == 0, err
    assert out.split() == [pair]
    again = tmp_path / "again.tar"
    assert cli("store", "export", "pair", "-o", again, "--store", store)[0] == 0
    assert bundle.read_bytes() == again.read_bytes()  # the same objects give the same bundle
    fresh = tmp_path / "fresh"
    code, out, err = cli("store", "import", bundle, "--store", fresh)
    assert code == 0, err
    assert "3 object(s) (3 new) and 1 name(s)" in err  # the composite and both submodels
    for rel, data in _listing(fresh).items():
        if rel.startswith("objects/"):
            assert (store / rel).read_bytes() == data  # the very same objects
    assert cli("store", "verify", "--store", fresh)[0] == 0
    # The imported composite predicts what the original does.
    results = []
    for st in (store, fresh):
        code, out, err = cli("rollout", "pair", "--data", small_data["dir"] / "c.h5", "--json", "--store", st)
        assert code == 0, err
        results.append(json.loads(out.strip().splitlines()[-1]))
    assert results[0] == results[1]
    code, _, err = cli("store", "import", bundle, "--store", fresh)  # importing twice changes nothing
    assert code == 0
    assert "(0 new)" in err


def _rewrite(bundle, out, edit):
    """A copy of ``bundle`` with each member's bytes passed through ``edit(name, data)``."""
    members = []
    with tarfile.open(bundle) as tar:
        for m in tar.getmembers():
            f = tar.extractfile(m)
            assert f is not None, f"{m.name} is not a regular file"
            members.append((m.name, f.read()))
    buf = io.BytesIO()
    with tarfile.open(fileobj=buf, mode="w") as tar:
        for name, data in members:
            data = edit(name, data)
            info = tarfile.TarInfo(name)
            info.size = len(data)
            tar.addfile(info, io.BytesIO(data))
    out.write_bytes(buf.getvalue())
    return out


def _manifest_edit(change):
    def edit(name, data):
        if name != "phctl-bundle.json":
            return data
        manifest = json.loads(data)
        change(manifest)
        return json.dumps(manifest).encode()

    return edit


def _flip_object_byte(name, data):
    return data[:-1] + bytes([data[-1] ^ 1]) if name.startswith("objects/") else data


@pytest.mark.parametrize(
    ("make", "code", "message"),
    [
        (lambda b, out: (out.write_bytes(b"not a tar file at all"), out)[1], 3, "not a readable tar archive"),
        (lambda b, out: _rewrite(b, out, _flip_object_byte), 3, "does not match its hash"),
        (
            lambda b, out: _rewrite(
                b,
                out,
                _manifest_edit(
                    lambda m: m["objects"].pop(0) if m["objects"][0] != m["names"]["pair"] else m["objects"].pop(1)
                ),
            ),
            3,
            "which the bundle lacks",
        ),
        (lambda b, out: _rewrite(b, out, _manifest_edit(lambda m: m.update(format_version=99))), 7, "upgrade phctl"),
        (
            lambda b, out: _rewrite(
                b, out, _manifest_edit(lambda m: m["names"].update({"../evil": m["names"]["pair"]}))
            ),
            3,
            "not a valid name",
        ),
    ],
    ids=["not-a-tar", "flipped-byte", "missing-submodel", "newer-format", "bad-name"],
)
def test_bad_bundles_leave_the_store_as_it_was(cli, store_with_pair, tmp_path, make, code, message):
    store, _ = store_with_pair
    bundle = tmp_path / "good.tar"
    assert cli("store", "export", "pair", "--out", bundle, "--store", store)[0] == 0
    target = tmp_path / "target"
    shutil.copytree(store, target)
    shutil.rmtree(target / "refs")
    shutil.rmtree(target / "objects")
    before = _listing(target)
    got, out, err = cli("store", "import", make(bundle, tmp_path / "bad.tar"), "--store", target)
    assert got == code, err
    assert message in err, err
    assert len(err.strip().splitlines()) == 1
    assert out == ""
    assert _listing(target) == before


def test_import_refuses_to_move_a_name_unless_forced(cli, store_with_pair, small_data, tmp_path):
    store, pair = store_with_pair
    bundle = tmp_path / "pair.tar"
    assert cli("store", "export", "pair", "--out", bundle, "--store", store)[0] == 0
    other = tmp_path / "other"
    shutil.copytree(small_data["store"], other)
    np.save(tmp_path / "C2.npy", 2 * small_data["C"])
    code, out, _ = cli("compose", "m1", "m2", "--coupling", tmp_path / "C2.npy", "--name", "pair", "--store", other)
    theirs = out.strip().splitlines()[-1]
    before = _listing(other)
    code, _, err = cli("store", "import", bundle, "--store", other)
    assert code == 3
    assert "already names another object" in err
    assert _listing(other) == before
    assert cli("store", "import", bundle, "--force", "--store", other)[0] == 0
    code, out, _ = cli("store", "show", "pair", "--store", other)
    assert json.loads(out)["hash"] == pair != theirs


def test_export_of_unknown_ref_writes_nothing(cli, store_with_pair, tmp_path):
    store, _ = store_with_pair
    code, _, err = cli("store", "export", "pair", "nosuch", "--out", tmp_path / "x.tar", "--store", store)
    assert code == 4
    assert not (tmp_path / "x.tar").exists()
    assert not list(tmp_path.glob(".x.tar*"))
    missing = tmp_path / "no-store"  # commands that need objects or names create no store
    for args in (("export", "pair", "-o", tmp_path / "y.tar"), ("name", "pair", "other"), ("unname", "pair")):
        code, _, err = cli("store", *args, "--store", missing)
        assert code == 4, err
        assert len(err.strip().splitlines()) == 1, err
    assert not missing.exists()
    assert not (tmp_path / "y.tar").exists()

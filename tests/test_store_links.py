"""The store never acts outside its root: links planted in it are damage, never followed.

Each test plants a symbolic link (to a file or a directory outside the store) where the
store keeps its own entries, runs every store verb through the CLI, and checks that the
outside files are all still there with their bytes, that verify and gc report the link
(exit 5), and that gc still deletes what is really unreachable.
"""

import hashlib
import os

import pytest
from helpers.models import make_model

from phctl.errors import StoreDamagedError
from phctl.io.checkpoints import remove_checkpoint, save_checkpoint
from phctl.io.models import collect_garbage, encode_phnn
from phctl.io.store import Store


def _outside(tmp_path):
    """A directory outside the store: a file named like an object, a hidden temporary, a ref-like file."""
    out = tmp_path / "outside"
    (out / "dir").mkdir(parents=True)
    (out / "dir" / ("f" * 62)).write_text("keep")
    (out / "dir" / ".x.tmp").write_text("keep")
    (out / "file").write_text("f" * 64 + "\n")
    return out


def _snapshot(out):
    return {p.relative_to(out).as_posix(): p.read_bytes() for p in sorted(out.rglob("*")) if p.is_file()}


def _store(tmp_path):
    """A store with one named object and one unreachable one."""
    st = Store(tmp_path / "store")
    named = st.put(encode_phnn(make_model(0), {}))
    orphan = st.put(encode_phnn(make_model(1), {}))
    st.set_ref("kept", named)
    return st, named, orphan


# Where a link can be planted: its path in the store, and what it points to (a file or a directory).
PLANTS = {
    "object directory": ("objects/ff", "dir"),
    "object file": ("objects/ab/" + "c" * 62, "dir/" + "f" * 62),
    "objects itself": ("objects", "dir"),
    "ref file": ("refs/evil", "file"),
    "refs itself": ("refs", "dir"),
    "temporary in objects": ("objects/ab/.obj.1.tmp", "dir/.x.tmp"),
    "temporary in refs": ("refs/.evil.1.tmp", "dir/.x.tmp"),
    "checkpoints area": ("checkpoints", "dir"),
    "lock": ("lock", "file"),
}


@pytest.mark.parametrize("where", list(PLANTS))
def test_no_store_verb_acts_through_a_planted_link(cli, tmp_path, where):
    out = _outside(tmp_path)
    st, named, orphan = _store(tmp_path)
    bundle = tmp_path / "b.tar"
    assert cli("store", "export", "kept", "--out", bundle, "--store", st.root)[0] == 0
    link, target = PLANTS[where]
    if link in ("objects", "refs"):  # the real one moves aside; the link takes its place
        os.rename(st.root / link, tmp_path / f"{link}.real")
    (st.root / link).unlink(missing_ok=True)  # the lock file, which the export made
    (st.root / link).parent.mkdir(parents=True, exist_ok=True)
    os.symlink(out / target, st.root / link)
    before = _snapshot(out)
    s = ("--store", st.root)

    for verb in (("ls",), ("ls", "--json"), ("show", named[:12]), ("show", "kept"), ("verify",)):
        code, _, err = cli("store", *verb, *s)
        assert code in (0, 4, 5), (verb, err)
        assert err.count("\n") <= 2, (verb, err)  # a note and an error line at most, never a traceback
    code, stdout, err = cli("store", "verify", *s)
    assert code == 5
    assert "symbolic link" in stdout
    assert str(link.split("/")[0]) in stdout
    for verb in (("gc", "--dry-run"), ("gc",)):
        code, _, err = cli("store", *verb, *s)
        assert code == 5, (verb, err)
        assert "symbolic link" in err
        assert (st.root / link).is_symlink()  # left where it was
    for verb in (
        ("name", "kept", "other"),
        ("unname", "other"),
        ("name", "kept", "evil"),
        ("export", "kept", "--out", tmp_path / "again.tar"),
        ("import", bundle),
    ):
        code, _, err = cli("store", *verb, *s)
        assert code in (0, 4, 5), (verb, err)
        assert "internal error" not in err
    assert _snapshot(out) == before  # nothing outside was deleted, written or moved
    assert (st.root / link).is_symlink()
    if link == "lock":  # gc cannot lock the store, so it deletes nothing
        assert orphan in st.list_objects()
    elif link not in ("objects", "refs"):
        assert st.has(named)
        assert orphan not in st.list_objects()  # gc deleted what was really unreachable


def test_verify_lists_every_link_and_gc_deletes_the_rest(cli, tmp_path):
    out = _outside(tmp_path)
    st, named, orphan = _store(tmp_path)
    os.symlink(out / "dir", st.root / "objects" / "ff")
    os.symlink(out / "file", st.root / "refs" / "evil")
    code, stdout, _ = cli("store", "verify", "--store", st.root)
    assert code == 5
    assert sorted(line.split()[0] for line in stdout.splitlines()) == sorted(
        [str(st.root / "objects" / "ff"), str(st.root / "refs" / "evil")]
    )
    code, stdout, err = cli("store", "gc", "--store", st.root)
    assert code == 5
    assert stdout.split() == [orphan]
    assert "2 symbolic link(s)" in err
    assert err.count("\n") == 2  # the note of what was deleted, and the one error line
    assert (out / "dir" / ("f" * 62)).read_text() == "keep"
    assert st.resolve("kept") == named
    (st.root / "objects" / "ff").unlink()
    (st.root / "refs" / "evil").unlink()
    assert cli("store", "gc", "--store", st.root)[0] == 0
    assert cli("store", "verify", "--store", st.root)[0] == 0


def test_reads_and_writes_refuse_links(tmp_path):
    """Library level: get, put, resolve, set_ref and the checkpoints never go through a link."""
    out = _outside(tmp_path)
    st = Store(tmp_path / "store")
    data = encode_phnn(make_model(0), {})
    digest = hashlib.sha256(data).hexdigest()
    (st.root / "objects").mkdir(parents=True)
    os.symlink(out / "dir", st.root / "objects" / digest[:2])
    with pytest.raises(StoreDamagedError, match="symbolic link"):
        st.put(data)
    with pytest.raises(StoreDamagedError, match="symbolic link"):
        st.get(digest)
    assert sorted(p.name for p in (out / "dir").iterdir()) == [".x.tmp", "f" * 62]  # nothing written there
    (st.root / "refs").mkdir()
    os.symlink(out / "file", st.root / "refs" / "evil")
    with pytest.raises(StoreDamagedError, match="symbolic link"):
        st.resolve("evil")
    assert "evil" not in st.refs()
    os.symlink(out / "dir", st.root / "checkpoints")
    with pytest.raises(StoreDamagedError, match="symbolic link"):
        save_checkpoint(st, "k" * 64, None)
    with pytest.raises(StoreDamagedError, match="symbolic link"):
        remove_checkpoint(st, "x.tmp")
    assert (out / "dir" / ".x.tmp").exists()
    with pytest.raises(StoreDamagedError, match="not an object hash"):
        st.path_of("../../outside/file")
    assert collect_garbage(st).links == sorted(
        [st.root / "checkpoints", st.root / "objects" / digest[:2], st.root / "refs" / "evil"]
    )


def test_a_fifo_in_place_of_an_object_is_damage_not_a_hang(tmp_path):
    st = Store(tmp_path / "store")
    digest = "ab" + "c" * 62
    st.path_of(digest).parent.mkdir(parents=True)
    os.mkfifo(st.path_of(digest))
    with pytest.raises(StoreDamagedError, match="not a regular file"):
        st.get(digest)
    assert digest not in st.list_objects()  # and verify, which re-hashes what it lists, does not hang on it
    assert collect_garbage(st).deleted == []

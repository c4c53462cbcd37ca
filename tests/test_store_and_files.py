"""The store, model objects and HDF5 files: round trips, verification, references."""

import os

import h5py
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import h5
from helpers.models import make_model

from phctl.data import Trajectories
from phctl.errors import InvalidInputError, ReferenceNotFoundError, StoreDamagedError
from phctl.io.hdf5 import read_trajectories, write_trajectories
from phctl.io.models import collect_garbage, decode, encode_composite, encode_phnn, load_model, reachable
from phctl.io.store import Store, check_name
from phctl.systems import Composite, chain_coupling


def test_object_layout_and_round_trip(tmp_path):
    st = Store(tmp_path)
    model = make_model()
    data = encode_phnn(model, {"seed": 0})
    d = st.put(data)
    path = tmp_path / "objects" / d[:2] / d[2:]
    assert path.read_bytes() == data
    assert len(d) == 64
    assert not os.access(path, os.W_OK) or os.geteuid() == 0
    assert oct(path.stat().st_mode & 0o777) == "0o444"
    assert st.put(data) == d  # idempotent
    back = load_model(st, d)
    x = jnp.asarray(np.random.default_rng(0).normal(size=(5, 2)), jnp.float32)
    u = jnp.ones((5, 1), jnp.float32)
    assert np.array_equal(jax.vmap(back.vector_field)(x, u), jax.vmap(model.vector_field)(x, u))


def test_composite_references_submodels_once(tmp_path):
    st = Store(tmp_path)
    a = st.put(encode_phnn(make_model(0), {}))
    b = st.put(encode_phnn(make_model(1), {}))
    C = chain_coupling(10)
    c = st.put(encode_composite([a] * 9 + [b], C, {}))
    assert len(st.list_objects()) == 3
    header, payload = decode(st.get(c))
    assert header["submodels"] == [a] * 9 + [b]
    assert payload == b""
    model = load_model(st, c)
    assert isinstance(model, Composite)
    assert model.subsystems[0] is model.subsystems[8]
    assert np.array_equal(np.asarray(model.coupling), C)


def test_damage_is_detected(tmp_path):
    st = Store(tmp_path)
    d = st.put(encode_phnn(make_model(), {}))
    path = st.path_of(d)
    os.chmod(path, 0o644)
    raw = bytearray(path.read_bytes())
    raw[-1] ^= 1
    path.write_bytes(bytes(raw))
    with pytest.raises(StoreDamagedError, match="no longer matches"):
        st.get(d)
    assert any(d in p for p in st.verify())
    assert st.put(encode_phnn(make_model(), {})) == d  # a good write repairs it
    assert st.verify() == []


def test_references(tmp_path):
    st = Store(tmp_path)
    d1 = st.put(encode_phnn(make_model(0), {}))
    d2 = st.put(encode_phnn(make_model(1), {}))
    st.set_ref("sub1", d1)
    assert st.resolve("sub1") == d1
    assert st.resolve(d2) == d2
    assert st.resolve(d2[:10]) == d2
    with pytest.raises(ReferenceNotFoundError, match="no model"):
        st.resolve("nope")
    # Force an ambiguous prefix: two fake objects sharing 6 digits.
    for suffix in ("a" * 56, "b" * 56):
        p = tmp_path / "objects" / "ab" / ("cdef" + suffix + "00")
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(b"x")
    with pytest.raises(ReferenceNotFoundError, match="ambiguous"):
        st.resolve("abcdef")
    for bad in ("../evil", "a/b", "x;rm -rf", ".hidden", "", "a b"):
        with pytest.raises(InvalidInputError):
            check_name(bad)
        with pytest.raises(ReferenceNotFoundError):
            st.resolve(bad)
    assert not (tmp_path.parent / "evil").exists()


def test_gc_keeps_what_names_reach(tmp_path):
    st = Store(tmp_path)
    a = st.put(encode_phnn(make_model(0), {}))
    b = st.put(encode_phnn(make_model(1), {}))
    orphan = st.put(encode_phnn(make_model(2), {}))
    comp = st.put(encode_composite([a, b], chain_coupling(2), {}))
    st.set_ref("both", comp)
    assert reachable(st) == {a, b, comp}
    assert collect_garbage(st, dry_run=True).deleted == [orphan]
    assert orphan in st.list_objects()
    assert collect_garbage(st).deleted == [orphan]
    assert sorted(st.list_objects()) == sorted([a, b, comp])


def test_hdf5_round_trip_and_minimal_files(tmp_path):
    rng = np.random.default_rng(0)
    data = Trajectories(rng.normal(size=(3, 11, 2)), rng.normal(size=(3, 10, 1)), 0.05)
    write_trajectories(tmp_path / "a.h5", data, system={"kind": "x"}, seed=7)
    back = read_trajectories(tmp_path / "a.h5")
    assert np.array_equal(back.states, data.states)
    assert back.controls is not None
    assert data.controls is not None
    assert np.array_equal(back.controls, data.controls)
    assert back.dt == 0.05
    assert back.meta["seed"] == 7
    assert back.meta["system"] == {"kind": "x"}
    assert back.content_hash() == data.content_hash()
    with h5py.File(tmp_path / "a.h5") as f:
        assert h5.dataset(f, "states").compression == "gzip"
        assert h5.dataset(f, "states").chunks is not None
        assert f.attrs["schema"] == "phctl.trajectories"
    with h5py.File(tmp_path / "min.h5", "w") as f:  # another tool's file: just the contract
        f["states"] = np.zeros((2, 5, 3), np.float32)
        f.attrs["dt"] = 0.1
    m = read_trajectories(tmp_path / "min.h5")
    assert m.controls is None
    assert m.state_dim == 3
    assert m.control_dim == 0
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []  # no temporaries left


def test_content_hash_ignores_path_and_metadata(tmp_path):
    data = Trajectories(np.ones((1, 3, 2)), None, 0.1)
    write_trajectories(tmp_path / "a.h5", data, seed=1)
    write_trajectories(tmp_path / "b.h5", data, seed=2)
    assert read_trajectories(tmp_path / "a.h5").content_hash() == read_trajectories(tmp_path / "b.h5").content_hash()
    other = Trajectories(np.ones((1, 3, 2)), None, 0.2)
    assert other.content_hash() != data.content_hash()


@pytest.mark.parametrize(
    ("build", "message"),
    [
        (lambda f: f.create_dataset("other", data=[1.0]), "no root dataset 'states'"),
        (lambda f: (f.create_dataset("states", data=np.zeros((2, 5))), f.attrs.create("dt", 0.1)), "rank 2"),
        (
            lambda f: (
                f.create_dataset("states", data=np.zeros((2, 5, 2))),
                f.create_dataset("controls", data=np.zeros((2, 5, 1))),
                f.attrs.create("dt", 0.1),
            ),
            "controls",
        ),
        (
            lambda f: (
                f.create_dataset("states", data=np.zeros((2, 5, 2))),
                f.create_dataset("controls", data=np.zeros((3, 4, 1))),
                f.attrs.create("dt", 0.1),
            ),
            "controls",
        ),
        (lambda f: (f.create_dataset("states", data=np.full((2, 5, 2), np.nan)), f.attrs.create("dt", 0.1)), "NaN"),
        (
            lambda f: (f.create_dataset("states", data=np.full((2, 5, 2), np.inf)), f.attrs.create("dt", 0.1)),
            "NaN or inf",
        ),
        (lambda f: f.create_dataset("states", data=np.zeros((2, 5, 2))), "'dt'"),
        (lambda f: (f.create_dataset("states", data=np.zeros((2, 5, 2))), f.attrs.create("dt", 0.0)), "> 0"),
        (lambda f: (f.create_dataset("states", data=np.zeros((2, 5, 2))), f.attrs.create("dt", -1.0)), "> 0"),
        (
            lambda f: (f.create_dataset("states", data=np.array([[["a"]]], dtype="S1")), f.attrs.create("dt", 0.1)),
            "dtype",
        ),
        (lambda f: (f.create_dataset("states", data=np.zeros((0, 5, 2))), f.attrs.create("dt", 0.1)), "shape"),
    ],
)
def test_bad_hdf5_files_are_refused(tmp_path, build, message):
    p = tmp_path / "bad.h5"
    with h5py.File(p, "w") as f:
        build(f)
    with pytest.raises(InvalidInputError, match=message):
        read_trajectories(p)


def test_missing_and_non_hdf5_files(tmp_path):
    with pytest.raises(InvalidInputError, match="no such file"):
        read_trajectories(tmp_path / "missing.h5")
    (tmp_path / "text.h5").write_text("hello")
    with pytest.raises(InvalidInputError, match="not an HDF5 file"):
        read_trajectories(tmp_path / "text.h5")
    good = tmp_path / "good.h5"
    write_trajectories(good, Trajectories(np.zeros((4, 200, 2)), None, 0.1))
    (tmp_path / "trunc.h5").write_bytes(good.read_bytes()[: good.stat().st_size // 2])
    with pytest.raises(InvalidInputError):
        read_trajectories(tmp_path / "trunc.h5")


def test_prefetched_reads_are_taken_once_and_only_for_the_unchanged_file(tmp_path, monkeypatch):
    from phctl.io import hdf5

    rng = np.random.default_rng(3)
    path = tmp_path / "d.h5"
    data = Trajectories(rng.normal(size=(2, 9, 2)), rng.normal(size=(2, 8, 1)), 0.05)
    write_trajectories(path, data)
    hdf5.prefetch_trajectories(path)
    ((_, future),) = hdf5._prefetched.values()
    future.result(timeout=30)
    with monkeypatch.context() as m:  # the prefetched result is returned: no second read
        m.setattr(hdf5, "_read_trajectories", lambda p: pytest.fail("read again"))
        back = read_trajectories(path)
    assert back.content_hash() == data.content_hash()
    assert hdf5._prefetched == {}  # taken: the next read reads the file
    assert read_trajectories(path).content_hash() == data.content_hash()

    hdf5.prefetch_trajectories(path)
    next(iter(hdf5._prefetched.values()))[1].result(timeout=30)
    changed = Trajectories(data.states + 1.0, data.controls, 0.05)
    write_trajectories(path, changed)  # after the prefetch: its result is stale
    assert read_trajectories(path).content_hash() == changed.content_hash()

    (tmp_path / "text.h5").write_text("hello")
    hdf5.prefetch_trajectories(tmp_path / "text.h5")
    with pytest.raises(InvalidInputError, match="not an HDF5 file"):  # the read's own error, raised by the reader
        read_trajectories(tmp_path / "text.h5")
    hdf5.prefetch_trajectories(tmp_path / "missing.h5")  # left for the read to report
    assert hdf5._prefetched == {}
    with pytest.raises(InvalidInputError, match="no such file"):
        read_trajectories(tmp_path / "missing.h5")
    hdf5.prefetch_trajectories(path)
    hdf5.prefetch_trajectories(tmp_path / "text.h5")  # one held at most: a read nobody took is dropped
    assert list(hdf5._prefetched) == [os.path.realpath(tmp_path / "text.h5")]
    with pytest.raises(InvalidInputError, match="not an HDF5 file"):
        read_trajectories(tmp_path / "text.h5")

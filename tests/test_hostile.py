"""Property-based hostile input: malformed files, couplings and references never crash phctl."""

import os

import h5py
import numpy as np
import pytest
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from phctl.errors import InvalidInputError, ReferenceNotFoundError, VersionError
from phctl.io.hdf5 import read_trajectories
from phctl.io.store import Store, check_name
from phctl.systems import check_coupling

# The profile every test here starts from (a hypothesis settings object, to pass as the parent).
SETTINGS = settings(deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])

dims = st.integers(0, 4)
values = st.sampled_from([0.0, 1.0, -3.5, np.nan, np.inf, -np.inf, 1e300, 1e-300])


@st.composite
def arrays(draw):
    kind = draw(st.sampled_from(["float64", "float32", "int32", "bool", "bytes", "complex"]))
    shape = tuple(draw(st.lists(dims, min_size=0, max_size=4)))
    if kind == "bytes":
        return np.full(shape, b"x", dtype="S1")
    with np.errstate(over="ignore"):  # 1e300 -> inf in float32 is part of the point
        arr = np.full(shape, draw(values)).astype(kind) if kind not in ("int32", "bool") else np.ones(shape, kind)
        if arr.size and draw(st.booleans()):
            arr.flat[draw(st.integers(0, arr.size - 1))] = draw(values) if kind.startswith("float") else 0
    return arr


@st.composite
def hdf5_files(draw):
    spec = {}
    if draw(st.booleans()):
        spec["states"] = (
            draw(arrays())
            if draw(st.booleans())
            else np.zeros((draw(st.integers(0, 3)), draw(st.integers(0, 4)), draw(st.integers(0, 3))))
        )
    if draw(st.booleans()):
        spec["controls"] = draw(arrays())
    spec["dt"] = draw(
        st.one_of(
            st.none(),
            st.floats(allow_nan=True, allow_infinity=True),
            st.just("0.01"),
            st.just([0.01, 0.02]),
            st.integers(-5, 5),
        )
    )
    spec["group_states"] = draw(st.booleans()) and "states" not in spec
    spec["schema_version"] = draw(st.sampled_from([None, 1, 2, 3]))
    if draw(st.booleans()):  # schema 2: ragged lengths, hostile or not
        spec["lengths"] = draw(st.one_of(arrays(), st.lists(st.integers(-2, 8), min_size=0, max_size=5).map(np.array)))
    if draw(st.booleans()):  # schema 2: sample times, increasing or not
        spec["time"] = draw(
            st.one_of(arrays(), st.just(np.cumsum(np.full((3, 4), 0.1), axis=1)), st.just(np.zeros((3, 4))))
        )
    if draw(st.booleans()):  # schema 3: a mask, of the states' shape ("like") or hostile
        spec["mask"] = draw(st.one_of(arrays(), st.just("like")))
    return spec


def write(path, spec):
    with h5py.File(path, "w") as f:
        if "states" in spec:
            f.create_dataset("states", data=spec["states"])
        elif spec["group_states"]:
            f.create_group("states")
        if "controls" in spec:
            f.create_dataset("controls", data=spec["controls"])
        for name in ("lengths", "time"):
            if name in spec:
                f.create_dataset(name, data=spec[name])
        if isinstance(spec.get("mask"), np.ndarray):
            f.create_dataset("mask", data=spec["mask"])
        elif "mask" in spec and isinstance(spec.get("states"), np.ndarray):
            f.create_dataset("mask", data=np.ones(spec["states"].shape, bool))
        if spec["dt"] is not None:
            f.attrs["dt"] = spec["dt"]
        if spec["schema_version"] is not None:
            f.attrs["schema"] = "phctl.trajectories"
            f.attrs["schema_version"] = spec["schema_version"]


@settings(SETTINGS, max_examples=200)
@given(spec=hdf5_files())
def test_reader_accepts_or_refuses_cleanly(tmp_path, spec):
    p = tmp_path / "f.h5"
    write(p, spec)
    try:
        data = read_trajectories(p)
    except (InvalidInputError, VersionError) as e:
        assert "\n" not in str(e)
        assert str(p) in str(e)
        return
    N, T1, n = data.states.shape
    assert N >= 1
    assert T1 >= 2
    assert n >= 1
    assert data.dt > 0
    assert np.isfinite(data.dt)
    assert np.all(np.isfinite(data.states))
    if data.controls is not None:
        assert data.controls.shape[:2] == (N, T1 - 1)
        assert np.all(np.isfinite(data.controls))
    lengths = data.valid_lengths()
    assert lengths.shape == (N,)
    assert np.all((lengths >= 2) & (lengths <= T1))
    steps = data.step_sizes()
    assert np.all(np.isfinite(steps))
    assert np.all(steps[data.transition_mask()] > 0)  # every transition that is data takes time
    assert np.all(steps[~data.transition_mask()] == 0)
    if data.mask is not None:  # only a mask of the states' shape that masks something
        assert data.mask.dtype == bool
        assert data.mask.shape == data.states.shape
        assert data.mask.any()
        assert not data.mask[~(np.arange(T1)[None, :] < lengths[:, None])].any()  # never the padding


@settings(SETTINGS, max_examples=30)
@given(spec=hdf5_files(), cut=st.floats(0.0, 0.99))
def test_cli_refuses_bad_and_truncated_files_in_one_line(cli, small_data, tmp_path, spec, cut):
    p = tmp_path / "f.h5"
    write(p, spec)
    if cut > 0.5:  # truncated at a random point
        raw = p.read_bytes()
        p.write_bytes(raw[: int(len(raw) * (cut - 0.5) * 2)])
    try:
        read_trajectories(p)
        return  # a valid file: not hostile input
    except (InvalidInputError, VersionError):
        pass
    out = tmp_path / "pred.h5"
    before = sorted(os.listdir(tmp_path)) + sorted(os.listdir(small_data["store"]))
    code, stdout, err = cli("rollout", "m1", "--data", p, "--out", out, "--store", small_data["store"])
    assert code in (3, 7)
    assert len(err.strip().splitlines()) == 1
    assert "Traceback" not in err
    assert sorted(os.listdir(tmp_path)) + sorted(os.listdir(small_data["store"])) == before


@st.composite
def couplings(draw):
    n = draw(st.integers(0, 6))
    m = draw(st.sampled_from([n, n + 1, 4]))
    A = np.array(draw(st.lists(st.floats(-5, 5), min_size=n * m, max_size=n * m)), float).reshape(n, m)
    how = draw(st.sampled_from(["raw", "skew", "skew+diag", "nan"]))
    if how.startswith("skew") and n == m:
        A = A - A.T
        if how == "skew+diag" and n >= 2:
            A[0, 1] += 1.0
            A[1, 0] -= 1.0
    if how == "nan" and A.size:
        A.flat[0] = np.nan
    return A


@settings(SETTINGS, max_examples=200)
@given(C=couplings())
@example(C=np.diag([5e-125, 0.0, 0.0, 0.0]))  # found by hypothesis: tiny, within tolerance
def test_couplings_are_checked(C):
    dims = (2, 2)
    try:
        check_coupling(C, dims)
    except InvalidInputError as e:
        assert "\n" not in str(e)
        return
    # check_coupling's tolerance is documented as relative to the largest entry (at least 1), so
    # a float32-written C passes; an accepted C is skew and block-zero up to exactly that.
    tol = 1e-6 * max(1.0, float(np.max(np.abs(C))))
    assert C.shape == (4, 4)
    assert np.all(np.isfinite(C))
    assert np.max(np.abs(C + C.T)) <= tol
    assert np.max(np.abs(C[:2, :2])) <= tol
    assert np.max(np.abs(C[2:, 2:])) <= tol


@settings(SETTINGS, max_examples=20)
@given(C=couplings())
def test_cli_compose_refuses_bad_couplings(cli, small_data, tmp_path, C):
    np.save(tmp_path / "C.npy", C)
    before = sorted(Store(small_data["store"]).list_objects())
    code, out, err = cli("compose", "m1", "m2", "--coupling", tmp_path / "C.npy", "--store", small_data["store"])
    if code == 0:
        return
    assert code == 3
    assert len(err.strip().splitlines()) == 1
    assert sorted(Store(small_data["store"]).list_objects()) == before


refs = st.text(alphabet=st.sampled_from(list("ab01/.\\;|&$`'\" *?~\n")), min_size=1, max_size=12)


@settings(SETTINGS, max_examples=200)
@given(ref=refs)
def test_references_cannot_escape_the_store(tmp_path, ref):
    (tmp_path / "secret").write_text("0" * 64 + "\n")  # a file outside refs/ that looks like a ref
    st_ = Store(tmp_path / "store")
    (tmp_path / "store" / "refs").mkdir(parents=True, exist_ok=True)
    with pytest.raises(ReferenceNotFoundError):
        st_.resolve(ref)
    if any(c in ref for c in "/\\;|&$`'\" *?~\n") or ref.startswith("."):
        with pytest.raises(InvalidInputError):
            check_name(ref)

"""HDF5 trajectory files: the interchange contract, and the metadata phctl adds.

Contract (all a reader needs): root dataset ``states`` [N, T+1, n]; root dataset
``controls`` [N, T, m], absent for an unforced system; root attribute ``dt`` > 0.
phctl also writes root attributes ``schema`` = "phctl.trajectories",
``schema_version``, ``system`` (JSON; a root string dataset of that name when it
exceeds HDF5's 64 KiB attribute limit), ``subsystem_state_dims``, ``seed``,
``phctl_version``, for a system wired by name ``coordinates`` (JSON list of
``part.coordinate``), and for noisy simulated measurements ``noise_std`` with the
noise-free ``states_clean`` dataset, with chunked, gzip-compressed arrays.

Schema version 2 adds two optional root datasets for measured data: ``time``
[N, T+1] (each trajectory's sample times, strictly increasing; then ``dt`` may be
left out) and ``lengths`` [N] (trajectory i is its first lengths[i] >= 2 states;
the rest is padding, the only place NaN is allowed). Version-1 files read as
before; phctl writes version 2 only for data that carry times or lengths.

Schema version 3 adds the optional root dataset ``mask`` [N, T+1, n] (bool, or integers
0 and 1): True (1) where a sample is not to be trusted, a sensor that clipped
(``phctl import-csv --clip-above``); training and rollout metrics leave those samples
out. A mask that masks nothing reads as none. phctl writes version 3 only for data with a
mask, so that a phctl older than masks refuses them ("upgrade phctl") instead of training
on the clipped samples.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import json
import os
import threading
from pathlib import Path
from typing import Any, NoReturn, cast

import numpy as np

from .. import __version__
from ..data import Trajectories
from ..errors import InvalidInputError, VersionError
from .atomic import atomic_path

SCHEMA = "phctl.trajectories"
SCHEMA_VERSION = 3  # the newest this phctl reads and writes


def _fail(path, what: str) -> NoReturn:
    raise InvalidInputError(f"{path}: {what}")


def _numeric(path, name: str, ds, rank: int = 3) -> np.ndarray:
    import h5py

    if not isinstance(ds, h5py.Dataset):
        _fail(path, f"'{name}' is not a dataset")
    if ds.dtype.kind not in "fiu":
        _fail(path, f"dataset '{name}' has dtype {ds.dtype}; it must hold real numbers")
    if ds.ndim != rank:
        _fail(path, f"dataset '{name}' has rank {ds.ndim} (shape {ds.shape}); expected rank {rank}")
    return np.asarray(ds[()], dtype=np.float64)


def _check_finite(path, name: str, arr: np.ndarray, valid: np.ndarray | None) -> None:
    """NaN or inf only where ``valid`` (rows [N, T']) is False: in the padding."""
    bad = ~np.isfinite(arr)
    if valid is not None:
        bad &= valid.reshape(valid.shape + (1,) * (arr.ndim - 2))
    if np.any(bad):
        where = " outside the padding (past each trajectory's length)" if valid is not None else ""
        _fail(path, f"dataset '{name}' contains {int(bad.sum())} NaN or inf value(s){where}; clean the data first")


def _lengths(path, f, N: int, T1: int) -> np.ndarray | None:
    if "lengths" not in f:
        return None
    raw = _numeric(path, "lengths", f["lengths"], rank=1)
    if raw.shape != (N,):
        _fail(path, f"'lengths' has shape {raw.shape}; it needs one length per trajectory, ({N},)")
    if not np.all(np.isfinite(raw)) or np.any(raw != np.round(raw)):
        _fail(path, "'lengths' must hold whole numbers")
    lengths = raw.astype(np.int64)
    if np.any(lengths < 2) or np.any(lengths > T1):
        i = int(np.argmax((lengths < 2) | (lengths > T1)))
        _fail(path, f"lengths[{i}] = {lengths[i]}; each must be at least 2 states and at most the {T1} stored")
    return lengths


def _times(path, f, N: int, T1: int, valid_states: np.ndarray | None) -> np.ndarray | None:
    if "time" not in f:
        return None
    time = _numeric(path, "time", f["time"], rank=2)
    if time.shape != (N, T1):
        _fail(path, f"'time' has shape {time.shape}; 'states' needs one time per state, ({N}, {T1})")
    _check_finite(path, "time", time[..., None], valid_states)
    steps = np.diff(time, axis=1)
    live = np.ones_like(steps, bool) if valid_states is None else valid_states[:, 1:]
    if np.any(live & ~(steps > 0)):
        i, t = (int(v) for v in np.argwhere(live & ~(steps > 0))[0])
        _fail(
            path, f"'time' of trajectory {i} does not increase at sample {t + 1} ({time[i, t]} then {time[i, t + 1]})"
        )
    return time


def _mask(path, f, shape: tuple[int, ...], valid_states: np.ndarray | None) -> np.ndarray | None:
    """The optional 'mask' dataset: bool or integers 0 and 1, shaped like 'states'; False in
    the padding; None where it is absent or masks nothing."""
    import h5py

    if "mask" not in f:
        return None
    ds = f["mask"]
    if not isinstance(ds, h5py.Dataset):
        _fail(path, "'mask' is not a dataset")
    if ds.dtype.kind not in "biu":
        _fail(path, f"dataset 'mask' has dtype {ds.dtype}; it must be bool (or integers 0 and 1), True where masked")
    if ds.shape != shape:
        _fail(path, f"'mask' has shape {ds.shape}; it needs one flag per sample, the shape of 'states' {shape}")
    raw = np.asarray(ds[()])
    if raw.dtype.kind != "b" and np.any((raw != 0) & (raw != 1)):
        _fail(path, "dataset 'mask' must hold only 0 and 1 (or True and False), 1 where a sample is masked")
    mask = raw.astype(bool)
    if valid_states is not None:
        mask &= valid_states[..., None]
    return mask if mask.any() else None


def _fill_padding(arr: np.ndarray, lengths: np.ndarray, offset: int, value: str) -> np.ndarray:
    """Padding (index >= lengths + offset) replaced by the last valid row ("last") or 0 ("zero")."""
    out = arr.copy()
    for i, n in enumerate(lengths + offset):
        if n < out.shape[1]:
            out[i, n:] = out[i, n - 1] if value == "last" else 0.0
    return out


# The read started ahead by prefetch_trajectories: the file's identity when the read began,
# and the read's outcome, keyed by real path; read_trajectories takes it out.
_prefetched: dict[str, tuple[tuple[int, int, int], concurrent.futures.Future[Trajectories]]] = {}
_prefetch_lock = threading.Lock()


def _identity(path: str | os.PathLike) -> tuple[str, tuple[int, int, int]] | None:
    """(real path, (inode, size, mtime in ns)), or None where it cannot be stat'ed."""
    try:
        st = os.stat(path)
    except (OSError, ValueError):
        return None
    return os.path.realpath(path), (st.st_ino, st.st_size, st.st_mtime_ns)


def prefetch_trajectories(path: str | os.PathLike) -> None:
    """Start reading ``path`` in a background thread; the next :func:`read_trajectories`
    of the same, unchanged file takes that read's result, or raises its error.

    For a command with other work to do before it needs the data: importing JAX takes
    about a second, and h5py lets other threads run while it decompresses, so the read
    costs nothing. A file changed in between is read again. A path that cannot be
    stat'ed is left for the read to report.
    """
    ident = _identity(path)
    if ident is None:
        return
    key, stamp = ident
    future: concurrent.futures.Future[Trajectories] = concurrent.futures.Future()

    def work() -> None:
        try:
            future.set_result(_read_trajectories(path))
        except BaseException as e:  # noqa: BLE001 - handed to the reader, whatever it is
            future.set_exception(e)

    with _prefetch_lock:
        _prefetched.clear()  # one at most: a read nobody took (a command refused early) is dropped
        _prefetched[key] = (stamp, future)
    # Not a daemon: the process waits for a read it no longer needs (a second at most)
    # rather than finalise while HDF5 holds its lock in this thread.
    threading.Thread(target=work, name="phctl-prefetch").start()


def read_trajectories(path: str | os.PathLike) -> Trajectories:
    """Read and validate a trajectory file; every problem is an InvalidInputError."""
    ident = _identity(path)
    if ident is not None:
        with _prefetch_lock:
            entry = _prefetched.pop(ident[0], None)
        if entry is not None:
            stamp, future = entry
            concurrent.futures.wait([future])
            if _identity(path) == (ident[0], stamp):  # unchanged since the read began
                return future.result()  # or raises the read's error
    return _read_trajectories(path)


def _check_readable(path: Path) -> None:
    """Refuse a path that is not a readable HDF5 file, saying which it is."""
    import h5py

    if not path.exists():
        _fail(path, "no such file")
    if path.is_dir():
        _fail(path, "is a directory, not an HDF5 file")
    if not os.access(path, os.R_OK):
        _fail(path, "permission denied")
    try:
        is_hdf5 = h5py.is_hdf5(path)
    except OSError as e:
        _fail(path, f"cannot read: {e}")
    if not is_hdf5:
        _fail(path, "not an HDF5 file (expected datasets 'states', optional 'controls', attribute 'dt')")


def _optional(path, f, name: str, shape: tuple[int, ...], valid, what: str) -> np.ndarray | None:
    """The rank-3 dataset ``name`` if the file has it: of ``shape`` in its first axes, finite
    where ``valid``; ``what`` says the shape expected."""
    if name not in f:
        return None
    arr = _numeric(path, name, f[name])
    if arr.shape[: len(shape)] != shape:
        _fail(path, f"'{name}' has shape {arr.shape} but {what}")
    _check_finite(path, name, arr, valid)
    return arr


def _step(path, f, time: np.ndarray | None, valid_steps: np.ndarray | None) -> float:
    """The attribute 'dt', or else the mean step of the 'time' dataset."""
    if "dt" in f.attrs:
        dt = np.asarray(f.attrs["dt"])
        if dt.dtype.kind not in "fiu" or dt.size != 1:
            _fail(path, f"attribute 'dt' must be one number, got {f.attrs['dt']!r}")
        dt = float(dt.reshape(()))
        if not (np.isfinite(dt) and dt > 0):
            _fail(path, f"attribute 'dt' must be a finite number > 0, got {dt}")
        return dt
    if time is None:
        _fail(path, "root attribute 'dt' (the time step in seconds) is missing, and there is no 'time' dataset")
    live = np.diff(time, axis=1)[valid_steps if valid_steps is not None else slice(None)]
    return float(np.mean(live))


def _json(path, raw, what: str):
    try:
        return json.loads(raw.decode() if isinstance(raw, bytes) else raw)
    except (TypeError, ValueError, UnicodeDecodeError):
        _fail(path, f"the recorded '{what}' is not valid JSON")


_RECORDED = {  # the attributes phctl acts on: what each must be, in a file of n coordinates
    "seed": "an integer",
    "subsystem_state_dims": "a list of integers >= 1 adding up to the number of state coordinates",
    "noise_std": "finite numbers >= 0, one or one per state coordinate",
    "velocities": "the indices of the coordinates that hold velocities",
}


def _check_recorded(path, key: str, value, n: int) -> None:
    """Refuse a recorded attribute that is not what phctl writes (see ``_RECORDED``)."""
    arr = np.asarray(value)
    integers = arr.dtype.kind in "iu"
    if key == "seed":
        ok = integers and arr.ndim == 0
    elif key == "subsystem_state_dims":
        ok = integers and arr.ndim == 1 and arr.size >= 1 and bool(np.all(arr >= 1)) and int(arr.sum()) == n
    elif key == "noise_std":
        ok = arr.dtype.kind in "iuf" and arr.size in (1, n) and bool(np.all(np.isfinite(arr) & (arr >= 0)))
    else:  # velocities
        ok = integers and arr.ndim <= 1 and bool(np.all((arr >= 0) & (arr < n)))
    if not ok:
        _fail(path, f"attribute {key!r} must be {_RECORDED[key]}, got {value!r}")


def _meta(path, f, n: int) -> dict:
    """The file's attributes phctl records: schema, seed, version, coordinate names, the system."""
    import h5py

    meta = {}
    for key in ("schema", "schema_version", "seed", "phctl_version", "subsystem_state_dims", "noise_std", "velocities"):
        if key in f.attrs:
            # h5py has no type hints, and what pyright infers for an attribute
            # (Empty or ndarray) leaves out the numpy scalars and strings it returns.
            v = cast(Any, f.attrs[key])
            if key in _RECORDED:
                _check_recorded(path, key, v, n)
            meta[key] = v.tolist() if isinstance(v, np.ndarray) else (v.item() if hasattr(v, "item") else v)
    if "coordinates" in f.attrs:
        names = _json(path, cast(Any, f.attrs["coordinates"]), "coordinates")
        if not (isinstance(names, list) and len(names) == n and all(isinstance(c, str) for c in names)):
            _fail(path, f"attribute 'coordinates' must list {n} names, one per state coordinate")
        meta["coordinates"] = names
    raw = f.attrs.get("system")
    if raw is None and isinstance(f.get("system"), h5py.Dataset):
        raw = cast(h5py.Dataset, f["system"])[()]  # a Dataset: checked just above
    if raw is not None:
        meta["system"] = _json(path, raw, "system")
        if not isinstance(meta["system"], dict):
            _fail(path, "the recorded 'system' must be a JSON object describing the system")
    return meta


def _read_file(path: Path) -> Trajectories:
    """The file's arrays and attributes, validated, with the padding as stored."""
    import h5py

    with h5py.File(path, "r") as f:
        if "states" not in f or not isinstance(f["states"], h5py.Dataset):
            _fail(path, "no root dataset 'states' [N, T+1, n]")
        states = _numeric(path, "states", f["states"])
        N, T1, n = states.shape
        if N < 1 or T1 < 2 or n < 1:
            _fail(
                path,
                f"'states' has shape {states.shape}; need N >= 1 trajectories of T+1 >= 2 states of dimension >= 1",
            )
        lengths = _lengths(path, f, N, T1)
        valid_states = None if lengths is None else np.arange(T1)[None, :] < lengths[:, None]
        valid_steps = None if valid_states is None else valid_states[:, 1:]
        _check_finite(path, "states", states, valid_states)
        needs = f"'states' {states.shape} needs controls of shape ({N}, {T1 - 1}, m)"
        controls = _optional(path, f, "controls", (N, T1 - 1), valid_steps, needs)
        states_clean = _optional(path, f, "states_clean", states.shape, valid_states, f"'states' {states.shape}")
        time = _times(path, f, N, T1, valid_states)
        dt = _step(path, f, time, valid_steps)
        mask = _mask(path, f, states.shape, valid_states)
        meta = _meta(path, f, n)
    return Trajectories(
        states=states,
        controls=controls,
        dt=dt,
        meta=meta,
        states_clean=states_clean,
        time=time,
        lengths=lengths,
        mask=mask,
    )


def _read_trajectories(path: str | os.PathLike) -> Trajectories:
    path = Path(path)
    _check_readable(path)
    try:
        data = _read_file(path)
    except InvalidInputError:
        raise
    except (OSError, KeyError, ValueError, TypeError) as e:
        _fail(path, f"cannot read HDF5 contents ({e}); the file may be truncated or damaged")
    meta = data.meta
    if meta.get("schema") == SCHEMA and int(meta.get("schema_version", 1)) > SCHEMA_VERSION:
        raise VersionError(
            f"{path}: written with schema version {meta['schema_version']} by a newer phctl "
            f"(this one reads up to {SCHEMA_VERSION}); upgrade phctl"
        )
    lengths = data.lengths
    if lengths is None:
        return data
    return dataclasses.replace(
        data,
        states=_fill_padding(data.states, lengths, 0, "last"),
        states_clean=None if data.states_clean is None else _fill_padding(data.states_clean, lengths, 0, "last"),
        controls=None if data.controls is None else _fill_padding(data.controls, lengths, -1, "zero"),
        time=None if data.time is None else _fill_padding(data.time[..., None], lengths, 0, "last")[..., 0],
    )


def _schema_version(data: Trajectories) -> int:
    """Files stay version 1 unless they need 2 (sample times or lengths) or 3 (a mask)."""
    if data.mask is not None:
        return 3
    return 2 if data.time is not None or data.lengths is not None else 1


def _write_arrays(f, data: Trajectories) -> None:
    """The float arrays, chunked per trajectory and compressed, their padding written as NaN."""
    padded = data.lengths is not None
    for name, arr, offset in (
        ("states", data.states, 0),
        ("controls", data.controls, -1),
        ("states_clean", data.states_clean, 0),
        ("time", data.time, 0),
    ):
        if arr is None:
            continue
        arr = np.asarray(arr)
        if padded:  # padding is written as NaN: no reader can take it for data
            assert data.lengths is not None
            arr = arr.astype(np.float64, copy=True)
            for i, length in enumerate(np.asarray(data.lengths) + offset):
                arr[i, length:] = np.nan
        chunks = (1, min(arr.shape[1], 1024), *arr.shape[2:]) if arr.size else None
        f.create_dataset(name, data=arr, chunks=chunks, compression="gzip", compression_opts=4, shuffle=True)


def write_trajectories(
    path: str | os.PathLike,
    data: Trajectories,
    *,
    system: dict | None = None,
    subsystem_state_dims=None,
    seed: int | None = None,
    coordinates: list[str] | None = None,
    measurement: dict[str, Any] | None = None,
    extra: dict[str, np.ndarray] | None = None,
) -> None:
    """Write atomically: a reader never sees a half-written file.

    ``measurement`` says how the states were measured, as attributes: ``noise_std`` (the
    measurement noise's standard deviation) and ``velocities`` (the state coordinates that are
    velocities v = p / m, not the recorded system's momenta: ``phctl simulate --velocities``).

    ``extra`` adds root datasets (an ensemble rollout's ``states_std``, ``band_lower``,
    ``band_upper`` [N, T+1, n] and ``member_states`` [M, N, T+1, n]), written as given.
    """
    import h5py

    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as f:
            _write_arrays(f, data)
            for name, arr, dtype in (("lengths", data.lengths, np.int64), ("mask", data.mask, bool)):
                if arr is not None:
                    f.create_dataset(name, data=np.asarray(arr, dtype))
            for name, arr in (extra or {}).items():
                f.create_dataset(name, data=np.asarray(arr), compression="gzip", compression_opts=4, shuffle=True)
            f.attrs["dt"] = float(data.dt)
            f.attrs["schema"] = SCHEMA
            f.attrs["schema_version"] = _schema_version(data)
            f.attrs["phctl_version"] = __version__
            if system is not None:
                text = json.dumps(system, sort_keys=True, separators=(",", ":"))
                if len(text) < 60_000:
                    f.attrs["system"] = text
                else:  # HDF5 attributes hold at most 64 KiB: a large composite goes in a dataset
                    f.create_dataset("system", data=text, dtype=h5py.string_dtype())
            dims = subsystem_state_dims or [data.state_dim]
            f.attrs["subsystem_state_dims"] = np.asarray(dims, dtype=np.int64)
            if seed is not None:
                f.attrs["seed"] = int(seed)
            for key, value in (measurement or {}).items():
                f.attrs[key] = np.asarray(value, dtype=np.int64 if key == "velocities" else np.float64)
            if coordinates is not None:  # the state coordinates' names, part.coordinate (a wired system)
                f.attrs["coordinates"] = json.dumps(list(coordinates))

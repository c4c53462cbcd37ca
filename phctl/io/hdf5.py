"""HDF5 trajectory files: the interchange contract, and the metadata phctl adds.

Contract (all a reader needs): root dataset ``states`` [N, T+1, n]; root dataset
``controls`` [N, T, m], absent for an unforced system; root attribute ``dt`` > 0.
phctl also writes root attributes ``schema`` = "phctl.trajectories",
``schema_version``, ``system`` (JSON; a root string dataset of that name when it
exceeds HDF5's 64 KiB attribute limit), ``subsystem_state_dims``, ``seed``,
``phctl_version``, for a system wired by name ``coordinates`` (JSON list of
``part.coordinate``), and for noisy simulated measurements ``noise_std`` with the
noise-free ``states_clean`` dataset, with chunked, gzip-compressed arrays.
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any, NoReturn, cast

import numpy as np

from .._version import __version__
from ..data import Trajectories
from ..errors import InvalidInputError, VersionError
from .atomic import atomic_path

SCHEMA = "phctl.trajectories"
SCHEMA_VERSION = 1


def _fail(path, what: str) -> NoReturn:
    raise InvalidInputError(f"{path}: {what}")


def _numeric(path, name: str, ds) -> np.ndarray:
    if ds.dtype.kind not in "fiu":
        _fail(path, f"dataset '{name}' has dtype {ds.dtype}; it must hold real numbers")
    if ds.ndim != 3:
        _fail(path, f"dataset '{name}' has rank {ds.ndim} (shape {ds.shape}); expected rank 3")
    arr = np.asarray(ds[()], dtype=np.float64)
    if not np.all(np.isfinite(arr)):
        bad = int(np.size(arr) - np.count_nonzero(np.isfinite(arr)))
        _fail(path, f"dataset '{name}' contains {bad} NaN or inf value(s); clean the data first")
    return arr


def read_trajectories(path: str | os.PathLike) -> Trajectories:
    """Read and validate a trajectory file; every problem is an InvalidInputError."""
    import h5py

    path = Path(path)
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
    try:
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
            controls = None
            if "controls" in f:
                if not isinstance(f["controls"], h5py.Dataset):
                    _fail(path, "'controls' is not a dataset")
                controls = _numeric(path, "controls", f["controls"])
                if controls.shape[:2] != (N, T1 - 1):
                    _fail(
                        path,
                        f"'controls' has shape {controls.shape} but 'states' {states.shape} needs "
                        f"controls of shape ({N}, {T1 - 1}, m)",
                    )
            states_clean = None
            if "states_clean" in f:
                if not isinstance(f["states_clean"], h5py.Dataset):
                    _fail(path, "'states_clean' is not a dataset")
                states_clean = _numeric(path, "states_clean", f["states_clean"])
                if states_clean.shape != states.shape:
                    _fail(path, f"'states_clean' has shape {states_clean.shape} but 'states' {states.shape}")
            if "dt" not in f.attrs:
                _fail(path, "root attribute 'dt' (the time step in seconds) is missing")
            dt = np.asarray(f.attrs["dt"])
            if dt.dtype.kind not in "fiu" or dt.size != 1:
                _fail(path, f"attribute 'dt' must be one number, got {f.attrs['dt']!r}")
            dt = float(dt.reshape(()))
            if not (np.isfinite(dt) and dt > 0):
                _fail(path, f"attribute 'dt' must be a finite number > 0, got {dt}")
            meta = {}
            for key in ("schema", "schema_version", "seed", "phctl_version", "subsystem_state_dims", "noise_std"):
                if key in f.attrs:
                    # h5py has no type hints, and what pyright infers for an attribute
                    # (Empty or ndarray) leaves out the numpy scalars and strings it returns.
                    v = cast(Any, f.attrs[key])
                    meta[key] = v.tolist() if isinstance(v, np.ndarray) else (v.item() if hasattr(v, "item") else v)
            if "coordinates" in f.attrs:
                try:
                    names = json.loads(cast(Any, f.attrs["coordinates"]))
                except (TypeError, ValueError):
                    _fail(path, "the recorded 'coordinates' are not valid JSON")
                if not (isinstance(names, list) and len(names) == n and all(isinstance(c, str) for c in names)):
                    _fail(path, f"attribute 'coordinates' must list {n} names, one per state coordinate")
                meta["coordinates"] = names
            raw = f.attrs.get("system")
            if raw is None and isinstance(f.get("system"), h5py.Dataset):
                raw = cast(h5py.Dataset, f["system"])[()]  # a Dataset: checked just above
            if raw is not None:
                try:
                    meta["system"] = json.loads(raw.decode() if isinstance(raw, bytes) else raw)
                except (TypeError, ValueError, UnicodeDecodeError):
                    _fail(path, "the recorded 'system' is not valid JSON")
    except InvalidInputError:
        raise
    except (OSError, KeyError, ValueError, TypeError) as e:
        _fail(path, f"cannot read HDF5 contents ({e}); the file may be truncated or damaged")
    if meta.get("schema") == SCHEMA and int(meta.get("schema_version", 1)) > SCHEMA_VERSION:
        raise VersionError(
            f"{path}: written with schema version {meta['schema_version']} by a newer phctl "
            f"(this one reads up to {SCHEMA_VERSION}); upgrade phctl"
        )
    return Trajectories(states=states, controls=controls, dt=dt, meta=meta, states_clean=states_clean)


def write_trajectories(
    path: str | os.PathLike,
    data: Trajectories,
    *,
    system: dict | None = None,
    subsystem_state_dims=None,
    seed: int | None = None,
    coordinates: list[str] | None = None,
    noise_std: float | None = None,
) -> None:
    """Write atomically: a reader never sees a half-written file."""
    import h5py

    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as f:
            for name, arr in (
                ("states", data.states),
                ("controls", data.controls),
                ("states_clean", data.states_clean),
            ):
                if arr is None:
                    continue
                arr = np.asarray(arr)
                chunks = (1, min(arr.shape[1], 1024), arr.shape[2]) if arr.size else None
                f.create_dataset(name, data=arr, chunks=chunks, compression="gzip", compression_opts=4, shuffle=True)
            f.attrs["dt"] = float(data.dt)
            f.attrs["schema"] = SCHEMA
            f.attrs["schema_version"] = SCHEMA_VERSION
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
            if noise_std is not None:
                f.attrs["noise_std"] = float(noise_std)
            if coordinates is not None:  # the state coordinates' names, part.coordinate (a wired system)
                f.attrs["coordinates"] = json.dumps(list(coordinates))

"""Measured data written by h5py and scipy, not phctl: an oscillator sampled at jittered times,
ragged trajectories (HDF5 schema version 2)."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
from scipy.integrate import solve_ivp


def oscillator(t: float, x, k: float = 1.3, b: float = 0.2) -> list:
    """The damped oscillator q' = p, p' = -k q - b p (a linear spring-mass-damper of m = 1)."""
    q, p = x
    return [p, -k * q - b * p]


def measured(
    path: str | Path,
    *,
    n_traj: int = 5,
    samples: int = 80,
    jitter: float = 0.3,
    ragged: bool = True,
    seed: int = 0,
    with_dt: bool = False,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unforced damped oscillator sampled at jittered times (scipy), padded with NaN past each
    length. Returns what it wrote: (time, states, lengths)."""
    rng = np.random.default_rng(seed)
    lengths = rng.integers(samples // 2, samples + 1, n_traj) if ragged else np.full(n_traj, samples)
    lengths[0] = samples
    time = np.full((n_traj, samples), np.nan)
    states = np.full((n_traj, samples, 2), np.nan)
    for i, n in enumerate(lengths):
        steps = 0.05 * (1 + jitter * rng.uniform(-1, 1, n - 1))
        t = np.concatenate([[0.0], np.cumsum(steps)])
        sol = solve_ivp(oscillator, (0, t[-1]), rng.uniform(-1, 1, 2), t_eval=t, rtol=1e-10, atol=1e-12)
        time[i, :n], states[i, :n] = t, sol.y.T
    with h5py.File(path, "w") as f:
        f.create_dataset("states", data=states)
        f.create_dataset("time", data=time)
        if ragged:
            f.create_dataset("lengths", data=lengths)
        if with_dt:
            f.attrs["dt"] = 0.05
    return time, states, lengths

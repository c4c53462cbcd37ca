"""Tanks drained through an orifice (Torricelli), integrated by scipy and written by h5py, not
by phctl: dx/dt = (u - a sqrt(2 g x)) / A for one tank in cm, and two tanks in cascade with
both levels measured (the upper one drains into the lower). One long noisy recording, its
noise-free levels in ``states_clean``, driven by a pump flow held for random stretches."""

from __future__ import annotations

from pathlib import Path

import h5py
import numpy as np
from scipy.integrate import solve_ivp

AREA, ORIFICE, GRAVITY = 15.0, 0.1, 981.0  # cm^2, cm^2, cm/s^2


def _outflow(level: float) -> float:
    return ORIFICE * np.sqrt(2 * GRAVITY * max(level, 0.0))


def tank_field(x, u: float) -> list[float]:
    """One tank: dx/dt = (u - a sqrt(2 g x)) / A."""
    return [(u - _outflow(x[0])) / AREA]


def cascade_field(x, u: float) -> list[float]:
    """Two tanks: the upper one's outflow fills the lower one."""
    upper, lower = _outflow(x[0]), _outflow(x[1])
    return [(u - upper) / AREA, (upper - lower) / AREA]


def pump_flow(rng: np.random.Generator, steps: int, hold: int = 20) -> np.ndarray:
    """[steps, 1] pump flow in cm^3/s, piecewise constant over ``hold`` samples, in [5, 35]."""
    return np.repeat(rng.uniform(5.0, 35.0, steps // hold + 1), hold)[:steps, None]


def write_tanks(path: str | Path, field, n: int, *, samples: int, dt: float, seed: int, noise: float) -> np.ndarray:
    """One recording of ``samples`` states of ``field`` (n levels) with Gaussian sensor noise of
    std ``noise`` cm, integrated by scipy under a zero-order hold of the pump flow. Returns
    the noise-free levels [samples, n]."""
    rng = np.random.default_rng(seed)
    controls = pump_flow(rng, samples - 1)
    x, clean = rng.uniform(2.0, 8.0, n), []
    for u in controls[:, 0]:  # each held sample integrated exactly (no kink inside a step)
        sol = solve_ivp(lambda _, y, u=u: field(y, u), (0.0, dt), x, rtol=1e-10, atol=1e-10)
        clean.append(x)
        x = sol.y[:, -1]
    levels = np.vstack([*clean, x])
    with h5py.File(path, "w") as f:
        f.create_dataset("states", data=(levels + noise * rng.standard_normal(levels.shape))[None])
        f.create_dataset("states_clean", data=levels[None])
        f.create_dataset("controls", data=controls[None])
        f.attrs["dt"] = dt
    return levels

"""Plants with states that no sensor measures, simulated without phctl (docs/hidden.md).

SciPy's solvers at tight tolerances, the input held over each sample interval (the data
contract: u[t] acts from t to t + dt), one long recording each, only some coordinates
written to the HDF5 file (with h5py, by the interchange contract). Each function returns
the whole true state too, so that a test can compare the learned hidden coordinate with it.

  msd      m dq/dt = p, dp/dt = -k q - c p / m + u; the position q measured
  duffing  the Silverbox-like oscillator: m q'' + d q' + k q + a q^3 = u; q measured
  tanks    cascaded tanks in volts (Torricelli outflows, the upper tank overflowing above
           TANK_TOP into the lower one); the lower level measured
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
from scipy.integrate import solve_ivp


@dataclasses.dataclass(frozen=True)
class Recording:
    """One recording: the true states [T+1, n], the inputs [T, 1], the measured coordinates with noise [T+1, k]."""

    states: np.ndarray
    controls: np.ndarray
    measured: np.ndarray
    dt: float

    def write(self, path: Path) -> Path:
        """The measured coordinates and the inputs, as one trajectory (interchange contract only)."""
        import h5py

        with h5py.File(path, "w") as f:
            f["states"] = self.measured[None]
            f["controls"] = self.controls[None]
            f.attrs["dt"] = self.dt
        return Path(path)


def simulate(field, x0: np.ndarray, u: np.ndarray, dt: float, *, method: str = "DOP853", tol: float = 1e-9):
    """The states [T+1, n] of dx/dt = field(x, u[t]) over each interval [t dt, (t + 1) dt]."""
    xs = [np.asarray(x0, float)]
    for ut in u:
        sol = solve_ivp(lambda _, x, ut=ut: field(x, ut), (0.0, dt), xs[-1], method=method, rtol=tol, atol=tol)
        xs.append(sol.y[:, -1])
    return np.stack(xs)


def multisine(T: int, dt: float, seed: int, *, top: float, mean: float = 0.0, rms: float = 1.0) -> np.ndarray:
    """A random-phase multisine [T, 1] of equal amplitudes at the grid's frequencies up to ``top`` Hz."""
    rng = np.random.default_rng(seed)
    t = np.arange(T) * dt
    freqs = np.arange(1, T) / (T * dt)
    freqs = freqs[freqs <= top]
    phases = rng.uniform(0, 2 * np.pi, len(freqs))
    u = np.sum(np.cos(2 * np.pi * freqs[:, None] * t[None, :] + phases[:, None]), axis=0)
    return (mean + rms * u / np.sqrt(np.mean(u**2)))[:, None]


def _measure(states, index, noise: float, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed + 1000)
    y = states[:, index]
    return y + noise * rng.standard_normal(y.shape)


# --- a mass-spring-damper, position measured --------------------------------------------------

MSD = {"m": 1.0, "k": 1.0, "c": 0.3}


def msd_field(x, u, m=MSD["m"], k=MSD["k"], c=MSD["c"]):
    q, p = x
    return np.array([p / m, -k * q - c * p / m + u[0]])


def msd(T: int = 600, dt: float = 0.1, seed: int = 0, noise: float = 0.01) -> Recording:
    """One forced recording of the mass-spring-damper, from rest, q measured with ``noise``."""
    u = multisine(T, dt, seed, top=0.4, rms=0.7)
    states = simulate(msd_field, np.zeros(2), u, dt)
    return Recording(states, u, _measure(states, [0], noise, seed), dt)


# --- the Silverbox-like Duffing oscillator ------------------------------------------------------

DUFFING = {"m": 1.0, "d": 0.3, "k": 1.0, "a": 1.0}


def duffing_field(x, u, m=DUFFING["m"], d=DUFFING["d"], k=DUFFING["k"], a=DUFFING["a"]):
    q, p = x
    v = p / m
    return np.array([v, -k * q - a * q**3 - d * v + u[0]])


def duffing(T: int = 1024, dt: float = 0.2, seed: int = 0, noise: float = 0.01, rms: float = 0.2) -> Recording:
    """One multisine-driven recording (like the Silverbox's odd multisine), q measured: weakly
    nonlinear at rms 0.2, as the Silverbox (its best linear approximation's error about 15%)."""
    u = multisine(T, dt, seed, top=0.4, rms=rms)
    states = simulate(duffing_field, np.zeros(2), u, dt)
    return Recording(states, u, _measure(states, [0], noise, seed), dt)


# --- cascaded tanks -----------------------------------------------------------------------------

# Levels and pump voltage in volts; the grey-box structure of the nonlinearbenchmark.org plant
# (Schoukens and Noel, 2017): x1' = -k1 sqrt(x1) + k4 u, x2' = k2 sqrt(x1) - k3 sqrt(x2), the
# upper tank overflowing above TANK_TOP with a share k5 of the excess falling into the lower one.
TANKS = {"k1": 0.05, "k2": 0.05, "k3": 0.055, "k4": 0.03, "k5": 0.6}
TANK_TOP = 10.0
TANK_DT = 4.0


def tanks_field(x, u, k1=TANKS["k1"], k2=TANKS["k2"], k3=TANKS["k3"], k4=TANKS["k4"], k5=TANKS["k5"]):
    x1, x2 = np.maximum(x, 0.0)
    inflow = k4 * max(u[0], 0.0)
    d1 = inflow - k1 * np.sqrt(x1)
    spill = 0.0
    if x1 >= TANK_TOP and d1 > 0:  # full: the excess spills, a share of it into the lower tank
        spill, d1 = d1, 0.0
    return np.array([d1, k2 * np.sqrt(x1) - k3 * np.sqrt(x2) + k5 * spill])


def tanks(T: int = 1024, dt: float = TANK_DT, seed: int = 0, noise: float = 0.02) -> Recording:
    """One recording of ``T`` samples, the pump driven by a low-frequency multisine around 4.5 V,
    from the levels the mean input holds, the lower level measured with ``noise`` V."""
    u = np.clip(multisine(T, dt, seed, top=0.008, mean=4.5, rms=1.4), 0.0, 10.0)
    x1 = (TANKS["k4"] * 4.5 / TANKS["k1"]) ** 2
    x0 = np.array([x1, (TANKS["k2"] / TANKS["k3"]) ** 2 * x1])
    states = simulate(tanks_field, x0, u, dt, method="RK45", tol=1e-8)
    return Recording(states, u, _measure(states, [1], noise, seed), dt)


def r_squared(target: np.ndarray, features: np.ndarray) -> float:
    """R^2 of the least-squares fit of ``target`` [S] by an affine map of ``features`` [S, k]."""
    A = np.column_stack([np.ones(len(target)), features])
    coef, *_ = np.linalg.lstsq(A, target, rcond=None)
    residual = target - A @ coef
    return float(1 - np.sum(residual**2) / np.sum((target - target.mean()) ** 2))

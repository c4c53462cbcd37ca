"""Parts and composites that differ from the paper's, simulated without phctl.

Plain NumPy vector fields integrated by scipy's DOP853 at tight tolerances, the control
held constant over each step (the data contract: u[t] acts from t to t + dt). The tests
and benchmarks/identifiability.py write these trajectories to HDF5 with h5py by the
interchange contract (states, controls, dt), so phctl's own simulator plays no part.

Each part is port-Hamiltonian with state (dq, p) and J = [[0, 1], [-1, 0]]:
  duffing   H = p^2/2m + k dq^2/2 + a dq^4/4, linear damping (R = diag(0, b))
  cosh      H = p^2/2m + k (cosh dq - 1),      cubic damping  (R = diag(0, b p^2/m^2))
  linear    H = p^2/2m + k dq^2/2,             quadratic damping (R = diag(0, b |p|/m))
Two parts join as in the paper: part 2's spring pulls on part 1's mass (C[1, 2] = 1,
C[2, 1] = -1).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
from scipy.integrate import solve_ivp


@dataclasses.dataclass(frozen=True)
class Part:
    potential: str  # duffing, cosh or linear
    damping: str  # linear, cubic or quadratic
    m: float = 1.0
    k: float = 1.0
    a: float = 0.0
    b: float = 0.5

    def grad_h(self, x: np.ndarray) -> np.ndarray:
        dq, p = x[..., 0], x[..., 1]
        if self.potential == "duffing":
            dv = self.k * dq + self.a * dq**3
        elif self.potential == "cosh":
            dv = self.k * np.sinh(dq)
        else:
            dv = self.k * dq
        return np.stack([dv, p / self.m], axis=-1)

    def r22(self, x: np.ndarray) -> np.ndarray:
        p = x[..., 1]
        if self.damping == "linear":
            return np.full_like(p, self.b)
        if self.damping == "cubic":
            return self.b * p**2 / self.m**2
        return self.b * np.abs(p) / self.m

    def field(self, x: np.ndarray, u: np.ndarray) -> np.ndarray:
        """(J - R) grad H + G u for states (..., 2) and forces (..., 1)."""
        g = self.grad_h(x)
        return np.stack([g[..., 1], -g[..., 0] - self.r22(x) * g[..., 1] + u[..., 0]], axis=-1)


PAIR_COUPLING = np.array([[0, 0, 0, 0], [0, 0, 1, 0], [0, -1, 0, 0], [0, 0, 0, 0]], dtype=float)


def pair_field(parts: tuple[Part, Part], x: np.ndarray, u: np.ndarray) -> np.ndarray:
    """The composite of two parts through PAIR_COUPLING, x (..., 4), u (..., 2)."""
    g = np.concatenate([parts[0].grad_h(x[..., :2]), parts[1].grad_h(x[..., 2:])], axis=-1)
    own = np.concatenate([parts[0].field(x[..., :2], u[..., :1]), parts[1].field(x[..., 2:], u[..., 1:])], axis=-1)
    return own + g @ PAIR_COUPLING.T


def simulate(field, x0: np.ndarray, controls: np.ndarray, dt: float) -> np.ndarray:
    """States [N, T+1, n] from x0 [N, n] under piecewise-constant controls [N, T, m]."""
    N, n = x0.shape
    T = controls.shape[1]
    out = np.empty((N, T + 1, n))
    out[:, 0] = x = x0
    for t in range(T):
        u = controls[:, t]

        def rhs(_, y, u=u):
            return field(y.reshape(N, n), u).ravel()

        x = solve_ivp(rhs, (0.0, dt), x.ravel(), method="DOP853", rtol=1e-10, atol=1e-12).y[:, -1].reshape(N, n)
        out[:, t + 1] = x
    return out


def sine_forces(rng: np.random.Generator, N: int, T: int, dt: float, channels: list[int], m: int) -> np.ndarray:
    """A sin(w t + phi) per trajectory on the given input channels, zero on the others."""
    u = np.zeros((N, T, m))
    t = np.arange(T) * dt
    for c in channels:
        A, w, phi = rng.uniform(0, 1, (N, 1)), rng.uniform(0.5, 3, (N, 1)), rng.uniform(0, 2 * np.pi, (N, 1))
        u[:, :, c] = A * np.sin(w * t + phi)
    return u


def dataset(field, n: int, m: int, N: int, T: int, dt: float, seed: int, forced: list[int]):
    """(states, controls): x0 ~ U[-1, 1]^n, sine forces on ``forced``."""
    rng = np.random.default_rng(seed)
    x0 = rng.uniform(-1, 1, (N, n))
    u = sine_forces(rng, N, T, dt, forced, m)
    return simulate(field, x0, u, dt), u


def write_h5(path: Path, states: np.ndarray, controls: np.ndarray, dt: float) -> Path:
    """The interchange contract only: no phctl attributes."""
    import h5py

    with h5py.File(path, "w") as f:
        f["states"] = states
        f["controls"] = controls
        f.attrs["dt"] = dt
    return path

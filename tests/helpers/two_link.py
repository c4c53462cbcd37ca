"""A two-link arm simulated without phctl: the textbook equations of motion in (q, dq/dt),

    M(q) qdd + c(q, qd) + g(q) + f(qd) = B tau,

integrated by scipy's DOP853 at tight tolerances with each step's torque held (the data
contract: u[t] acts from t to t + dt), driven by multisine torques, and recorded as encoders
and drives give it: angles rounded to the encoder's step, velocities measured with noise or
taken from central differences of the rounded angles. The tests and benchmarks/linkages.py
write it to HDF5 with h5py by the interchange contract (states, controls, dt), so phctl's
own simulator and its two-link kind play no part.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
from scipy.integrate import solve_ivp


@dataclasses.dataclass(frozen=True)
class Arm:
    m1: float = 1.3
    m2: float = 0.7
    l1: float = 0.8
    lc1: float = 0.35
    lc2: float = 0.45
    I1: float = 0.06
    I2: float = 0.03
    g: float = 9.81
    b1: float = 0.08
    b2: float = 0.05
    mu1: float = 0.0
    mu2: float = 0.0
    delta: float = 0.05
    driven: tuple[int, ...] = (0, 1)  # the joints with a torque (acrobot: (1,), pendubot: (0,))

    @property
    def abc(self) -> tuple[float, float, float]:
        a = self.I1 + self.I2 + self.m1 * self.lc1**2 + self.m2 * (self.l1**2 + self.lc2**2)
        return a, self.m2 * self.l1 * self.lc2, self.I2 + self.m2 * self.lc2**2

    def mass(self, q: np.ndarray) -> np.ndarray:
        """M(q) [..., 2, 2] at q [..., 2]."""
        a, b, c = self.abc
        c2 = np.cos(q[..., 1])
        return np.stack([np.stack([a + 2 * b * c2, c + b * c2], -1), np.stack([c + b * c2, c + 0 * c2], -1)], -2)

    def acceleration(self, q, qd, tau) -> np.ndarray:
        _, b, _ = self.abc
        s2 = np.sin(q[1])
        coriolis = np.array([-b * s2 * (2 * qd[0] * qd[1] + qd[1] ** 2), b * s2 * qd[0] ** 2])
        k1 = (self.m1 * self.lc1 + self.m2 * self.l1) * self.g
        k2 = self.m2 * self.lc2 * self.g
        gravity = np.array([k1 * np.sin(q[0]) + k2 * np.sin(q[0] + q[1]), k2 * np.sin(q[0] + q[1])])
        viscous = np.array([self.b1, self.b2]) * qd
        coulomb = np.array([self.mu1, self.mu2]) * qd / np.sqrt(qd**2 + self.delta**2)
        force = np.zeros(2)
        force[list(self.driven)] = tau
        return np.linalg.solve(self.mass(q), force - coriolis - gravity - viscous - coulomb)

    def simulate(self, x0: np.ndarray, u: np.ndarray, dt: float) -> np.ndarray:
        """States (q1, q2, v1, v2) [T+1, 4] from x0 [4] under torques u [T, len(driven)]."""
        out = [np.asarray(x0, float)]
        for tau in u:

            def f(_t, x, tau=tau):
                return np.concatenate([x[2:], self.acceleration(x[:2], x[2:], tau)])

            sol = solve_ivp(f, (0.0, dt), out[-1], method="DOP853", rtol=1e-11, atol=1e-12)
            out.append(sol.y[:, -1])
        return np.asarray(out)


def multisine(rng: np.random.Generator, steps: int, dt: float, channels: int, amplitude: float) -> np.ndarray:
    """Torques [steps, channels]: a sum of 5 sines of random frequencies (0.2-3 Hz) and phases per channel."""
    t = np.arange(steps) * dt
    out = np.zeros((steps, channels))
    for j in range(channels):
        freq, phase = rng.uniform(0.2, 3.0, 5), rng.uniform(0, 2 * np.pi, 5)
        out[:, j] = amplitude / np.sqrt(5) * np.sin(2 * np.pi * freq[None, :] * t[:, None] + phase).sum(1)
    return out


@dataclasses.dataclass(frozen=True)
class Sensors:
    """How the arm is measured: angles rounded to ``encoder`` (0: exact), velocities with
    ``velocity_noise`` or, with ``differences``, the central differences of the rounded angles
    (one-sided at the ends)."""

    encoder: float = 2 * np.pi / 4096
    differences: bool = False
    velocity_noise: float = 0.0


def recording(
    arm: Arm, trajectories: int, steps: int, dt: float, *, seed: int = 0, amplitude: float = 2.0, sensors=Sensors()
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(measured states [N, T+1, 4], torques [N, T, m], true states [N, T+1, 4]), by ``sensors``."""
    encoder, differences, velocity_noise = sensors.encoder, sensors.differences, sensors.velocity_noise
    rng = np.random.default_rng(seed)
    xs, us = [], []
    for _ in range(trajectories):
        x0 = np.concatenate([rng.uniform(-1.0, 1.0, 2), rng.uniform(-1.0, 1.0, 2)])
        u = multisine(rng, steps, dt, len(arm.driven), amplitude)
        xs.append(arm.simulate(x0, u, dt))
        us.append(u)
    true, u = np.asarray(xs), np.asarray(us)
    measured = true.copy()
    if encoder:
        measured[..., :2] = np.round(true[..., :2] / encoder) * encoder
    if differences:
        measured[..., 2:] = np.gradient(measured[..., :2], dt, axis=1)
    elif velocity_noise:
        measured[..., 2:] += rng.normal(0.0, velocity_noise, measured[..., 2:].shape)
    return measured, u, true


def write(path: Path, states: np.ndarray, controls: np.ndarray, dt: float) -> Path:
    """The interchange contract, by h5py, with the coordinates' names and which are velocities."""
    import json

    import h5py

    with h5py.File(path, "w") as f:
        f["states"] = states
        if controls.shape[-1]:  # an unforced recording has none
            f["controls"] = controls
        f.attrs["dt"] = dt
        f.attrs["coordinates"] = json.dumps(["q1", "q2", "v1", "v2"])
        f.attrs["velocities"] = np.array([2, 3], np.int64)
    return path

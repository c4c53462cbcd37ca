"""Simulating true systems: initial states and controls in, trajectories out."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ._runtime.host import to_device
from .data import Trajectories
from .metrics import predict_trajectories


def sine_controls(rng: np.random.Generator, N: int, T: int, dt: float, m: int, channels) -> np.ndarray:
    """u = A sin(w t + phi) on the given channels, drawn per trajectory and channel; zero elsewhere.

    A ~ U(0, 1), w ~ U(0.5, 3) rad/s, phi ~ U(0, 2 pi); u_t is held over [t dt, (t+1) dt).
    """
    u = np.zeros((N, T, m))
    t = np.arange(T) * dt
    for c in channels:
        A = rng.uniform(0.0, 1.0, (N, 1))
        w = rng.uniform(0.5, 3.0, (N, 1))
        phi = rng.uniform(0.0, 2 * np.pi, (N, 1))
        u[:, :, c] = A * np.sin(w * t[None, :] + phi)
    return u


def simulate_system(system, x0: np.ndarray, controls: np.ndarray, dt: float) -> Trajectories:
    """RK4 in float64 from each initial state under its controls."""
    with jax.enable_x64(True):
        system64 = to_float64(system)
        states = predict_trajectories(
            system64, jnp.asarray(x0, jnp.float64), jnp.asarray(controls, jnp.float64), jnp.asarray(dt, jnp.float64)
        )
        states = np.asarray(states)
    return Trajectories(states=states, controls=np.asarray(controls, np.float64), dt=float(dt))


def to_float64(tree):
    """Cast a module's floating-point arrays to float64 (integer index arrays stay); call under x64."""
    return cast_floats(tree, jnp.float64)


def cast_floats(tree, dtype):
    """Cast a module's floating-point arrays to ``dtype`` (integer index arrays stay)."""

    def cast(a):
        is_float = isinstance(a, (np.ndarray, jax.Array)) and jnp.issubdtype(a.dtype, jnp.floating)
        return to_device(a, dtype) if is_float else a

    return jax.tree_util.tree_map(cast, tree)

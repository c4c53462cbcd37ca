"""Fixed-step RK4 (the paper's integrator), control held constant over each step."""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

VectorField = Callable[[Float[Array, " n"], Float[Array, " m"]], Float[Array, " n"]]


def rk4_step(f: VectorField, x: Float[Array, " n"], u: Float[Array, " m"], dt) -> Float[Array, " n"]:
    k1 = f(x, u)
    k2 = f(x + 0.5 * dt * k1, u)
    k3 = f(x + 0.5 * dt * k2, u)
    k4 = f(x + dt * k3, u)
    return x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


def rollout(f: VectorField, x0: Float[Array, " n"], controls: Float[Array, "T m"], dt) -> Float[Array, "T+1 n"]:
    """States x_0..x_T from x0 under controls u_0..u_{T-1}; ``dt`` is one step or one per step, [T]."""
    if jnp.ndim(dt) == 0:

        def step(x, u):
            xn = rk4_step(f, x, u, dt)
            return xn, xn

        _, xs = jax.lax.scan(step, x0, controls)
    else:

        def varying(x, u_dt):
            xn = rk4_step(f, x, u_dt[0], u_dt[1])
            return xn, xn

        _, xs = jax.lax.scan(varying, x0, (controls, dt))
    return jnp.concatenate([x0[None], xs], axis=0)

"""Fixed-step RK4 (the paper's integrator), control held constant over each step."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, overload

import jax
import jax.numpy as jnp
from jaxtyping import Array, Float

VectorField = Callable[[Float[Array, " n"], Float[Array, " m"]], Float[Array, " n"]]


Observe = Callable[[Float[Array, " n"], Float[Array, " m"]], tuple[Float[Array, " n"], Any]]


def rk4_step(f: VectorField, x: Float[Array, " n"], u: Float[Array, " m"], dt, k1=None) -> Float[Array, " n"]:
    """One RK4 step; ``k1``, when given, is f(x, u) computed already (the same bits)."""
    k1 = f(x, u) if k1 is None else k1
    k2 = f(x + 0.5 * dt * k1, u)
    k3 = f(x + 0.5 * dt * k2, u)
    k4 = f(x + dt * k3, u)
    return x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)


@overload
def rk4_rollout(f: VectorField, x0, controls, dt) -> Float[Array, "T+1 n"]: ...
@overload
def rk4_rollout(f: VectorField, x0, controls, dt, *, observe: Observe) -> tuple[Float[Array, "T+1 n"], Any]: ...
def rk4_rollout(f: VectorField, x0: Float[Array, " n"], controls: Float[Array, "T m"], dt, *, observe=None):
    """States x_0..x_T from x0 under controls u_0..u_{T-1}; ``dt`` is one step or one per step, [T].

    With ``observe``, a function of (x_t, u_t) that returns (f(x_t, u_t), anything), also
    the stacked anythings for t = 0..T-1: its f is the step's first stage, so the states
    are the same bits as without it and what it measures costs only its own extra work.
    """
    varying = jnp.ndim(dt) != 0

    def step(x, inputs):
        u, h = inputs if varying else (inputs, dt)
        k1, seen = (None, None) if observe is None else observe(x, u)
        xn = rk4_step(f, x, u, h, k1)
        return xn, (xn, seen)

    _, (xs, seen) = jax.lax.scan(step, x0, (controls, dt) if varying else controls)
    states = jnp.concatenate([x0[None], xs], axis=0)
    return states if observe is None else (states, seen)

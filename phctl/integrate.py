"""Fixed-step RK4 (the paper's integrator), control held constant over each step."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, overload

import jax
import jax.numpy as jnp
import numpy as np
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


def rk4_substeps(f: VectorField, x: Float[Array, " n"], u: Float[Array, " m"], dt, max_step, k1=None):
    """``dt`` in ceil(dt / max_step) equal RK4 steps under ``u`` (one where dt <= max_step: then
    :func:`rk4_step`'s bits); ``k1`` as there. A while loop: forward and forward-mode only."""
    n = jnp.maximum(jnp.ceil(dt / max_step), 1)
    sub = dt / n
    return jax.lax.fori_loop(1, n.astype(jnp.int32), lambda _, y: rk4_step(f, y, u, sub), rk4_step(f, x, u, sub, k1))


@overload
def rk4_rollout(f: VectorField, x0, controls, dt, *, max_step=None) -> Float[Array, "T+1 n"]: ...
@overload
def rk4_rollout(
    f: VectorField, x0, controls, dt, *, observe: Observe, max_step=None
) -> tuple[Float[Array, "T+1 n"], Any]: ...
def rk4_rollout(
    f: VectorField, x0: Float[Array, " n"], controls: Float[Array, "T m"], dt, *, observe=None, max_step=None
):
    """States x_0..x_T from x0 under controls u_0..u_{T-1}; ``dt`` is one step or one per step, [T].

    With ``observe``, a function of (x_t, u_t) that returns (f(x_t, u_t), anything), also
    the stacked anythings for t = 0..T-1: its f is the step's first stage, so the states
    are the same bits as without it and what it measures costs only its own extra work.

    With ``max_step`` (a scalar, traced or not), a step h longer than it is taken in
    ceil(h / max_step) equal RK4 substeps, the control held (:func:`rk4_substeps`; :func:`max_step_of` gives a
    recording's; a gap of dropped samples taken as one step leaves RK4's stability region). A
    step no longer than it is the one RK4 step of before, the same bits. Forward only: the
    substeps' count depends on h (a while loop), which reverse-mode differentiation does not take.
    """
    varying = jnp.ndim(dt) != 0

    def step(x, inputs):
        u, h = inputs if varying else (inputs, dt)
        k1, seen = (None, None) if observe is None else observe(x, u)
        xn = rk4_step(f, x, u, h, k1) if max_step is None else rk4_substeps(f, x, u, h, max_step, k1)
        return xn, (xn, seen)

    _, (xs, seen) = jax.lax.scan(step, x0, (controls, dt) if varying else controls)
    states = jnp.concatenate([x0[None], xs], axis=0)
    return states if observe is None else (states, seen)


GAP = 1.5  # a step longer than GAP times a recording's median step is split (:func:`max_step_of`)


def max_step_of(dt) -> float | None:
    """The longest RK4 step :func:`rk4_rollout` should take on steps ``dt`` (host values, one
    per transition; zeros, a ragged recording's padding, left out): GAP times their median, or
    None where no step is longer than that (uniform steps, jitter: every step taken whole)."""
    steps = np.asarray(dt, np.float64).ravel()
    steps = steps[steps > 0]
    if steps.size == 0:
        return None
    bound = GAP * float(np.median(steps))
    return bound if float(steps.max()) > bound else None

"""Hidden coordinates' start states: the encoder's estimate in training windows, and the
estimate of a whole trajectory's start for a rollout (docs/hidden.md).

A model with ``config.hidden`` coordinates has the measured ones first. A window's start is
its measured first state followed by the encoder's estimate of the hidden ones, from the
window's first ``hidden_samples`` measured samples and the inputs between them
(:meth:`phctl.models.PHNN.encode_hidden`); the loss compares the measured coordinates only.
A rollout of a whole trajectory starts from the encoder's estimate refined by damped
Gauss-Newton steps on the error of the simulated measured coordinates over those samples.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from ..integrate import rk4_rollout
from ..models import PHNN

START_STEPS = 20  # Gauss-Newton (Levenberg-Marquardt) steps of a rollout's hidden start


def hidden_count(model) -> int:
    """How many hidden coordinates ``model`` has (0: every coordinate is measured)."""
    return model.hidden if isinstance(model, PHNN) else 0


def window_start(model, x0, u, xs):
    """The full start state of a window (x0 [n] measured, u [K, m], xs [K, n]): x0 itself
    without hidden coordinates, else x0 and the encoder's estimate of the hidden ones."""
    if not hidden_count(model):
        return x0
    k = model.config.hidden_samples
    y = jnp.concatenate([x0[None], xs[: k - 1]])
    return jnp.concatenate([x0, model.encode_hidden(y, u[: k - 1]).astype(x0.dtype)])


def predict_window(model, x0, u, xs, dts, max_step=None):
    """The measured coordinates [K, n] of the RK4 rollout of one window from its start
    (:func:`window_start`); ``max_step``: :func:`phctl.integrate.rk4_rollout`'s (forward only)."""
    predicted = rk4_rollout(model.vector_field, window_start(model, x0, u, xs), u, dts, max_step=max_step)[1:]
    return predicted[:, : xs.shape[-1]]


def _scale(model, n: int, dtype):
    units = model.units
    return jnp.ones((n,), dtype) if units is None else units.scale[:n].astype(dtype)


def estimate_start(model: PHNN, y, u, dts, steps: int = START_STEPS, max_step=None):
    """The hidden start [h] of a trajectory from its first samples: y [k, n] measured (k =
    ``hidden_samples``), u [k - 1, m] and dts [k - 1] the transitions between them. The
    encoder's estimate, then ``steps`` Levenberg-Marquardt steps on the standardised error of
    the simulated measured coordinates at those k samples (a step is kept where it lowers it);
    ``max_step``: :func:`phctl.integrate.rk4_rollout`'s, a gap among them in substeps."""
    n = y.shape[-1]
    scale = _scale(model, n, y.dtype)
    h = model.encode_hidden(y, u).astype(y.dtype)
    if y.shape[0] < 2:  # one sample: the simulation does not depend on the hidden start
        return h

    def residual(hidden):
        x0 = jnp.concatenate([y[0], hidden])
        return ((rk4_rollout(model.vector_field, x0, u, dts, max_step=max_step)[:, :n] - y) / scale).reshape(-1)

    def cost(r):
        return jnp.sum(jnp.where(jnp.isfinite(r), r, jnp.inf) ** 2)

    def step(carry, _):
        hidden, damping, current = carry
        r = residual(hidden)
        jac = jax.jacfwd(residual)(hidden)
        normal = jac.T @ jac
        diag = jnp.diag(jnp.diag(normal)) + 1e-12 * jnp.eye(normal.shape[0], dtype=normal.dtype)
        candidate = hidden - jnp.linalg.solve(normal + damping * diag, jac.T @ r)
        new = cost(residual(candidate))
        better = jnp.isfinite(new) & (new < current)
        return (
            jnp.where(better, candidate, hidden),
            jnp.where(better, damping / 3, damping * 4),
            jnp.where(better, new, current),
        ), None

    start = (h, jnp.asarray(1e-2, y.dtype), cost(residual(h)))
    (h, _, _), _ = jax.lax.scan(step, start, None, length=steps)
    return h


@eqx.filter_jit
def simulate_hidden(model: PHNN, states, controls, steps, start_steps: int = START_STEPS, max_step=None):
    """Whole trajectories of a model with hidden coordinates: each one's hidden start estimated
    from its first ``hidden_samples`` measured samples (:func:`estimate_start`, ``start_steps``
    Gauss-Newton steps after the encoder), then simulated under all its inputs. states
    [N, T+1, n] measured, controls [N, T, m], steps [N, T]; returns the predicted states
    [N, T+1, n + hidden], measured coordinates first. ``max_step`` (an array, or None: every
    step whole) splits a gap's step, in the estimate and the simulation alike
    (:func:`phctl.metrics.step_limit` gives it)."""
    k = model.config.hidden_samples

    def one(y, u, dts):
        hidden = estimate_start(model, y[:k], u[: k - 1], dts[: k - 1], start_steps, max_step)
        return rk4_rollout(model.vector_field, jnp.concatenate([y[0], hidden]), u, dts, max_step=max_step)

    return jax.vmap(one)(states, controls, steps)

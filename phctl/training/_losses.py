"""The losses training minimises: the paper's one-step loss and the K-step loss of windows."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from ..integrate import rk4_step
from ..models import PHNN
from ._hidden import predict_window


def _standardised(model, error):
    """``error`` in the model's standardised units (a PHNN with units, an assembly's
    ``error_scale``, or a composite whose state-dependent term has units), so that the loss
    weighs every coordinate alike whatever its units; else as it is."""
    if isinstance(model, PHNN) and model.units is not None:  # the measured coordinates' (hidden ones come last)
        return error / model.units.scale[: error.shape[-1]].astype(error.dtype)
    scale = getattr(model, "error_scale", None)  # an Assembly (a part learned inside one)
    if scale is not None:
        return error / scale.astype(error.dtype)
    term = getattr(model, "state_coupling", None)
    scale = None if term is None else term.scale
    return error if scale is None else error / np.asarray(scale, error.dtype)


def one_step_loss(model, x, u, xn, dt):
    """Mean over the batch of the squared Euclidean error of the RK4 prediction (in the model's
    standardised units, if it has them)."""
    pred = jax.vmap(lambda xi, ui: rk4_step(model.vector_field, xi, ui, dt))(x, u)
    return jnp.mean(jnp.sum(_standardised(model, pred - xn) ** 2, axis=-1))


def multi_step_errors(model, x0, u, xs, dts, weights=None):
    """The errors [B, K, n] of the RK4 rollouts of windows (as :func:`multi_step_loss` takes them),
    in the model's standardised units (if it has them). With hidden coordinates, each window
    starts from its encoded hidden start and only the measured coordinates are compared. With
    ``weights`` [B, K, n] (0 or 1), times them: a masked coordinate's error is 0."""
    pred = jax.vmap(lambda x, uu, ys, dd: predict_window(model, x, uu, ys, dd))(x0, u, xs, dts)
    errors = _standardised(model, pred - xs)
    return errors if weights is None else errors * weights


def multi_step_loss(model, x0, u, xs, dts, weights=None):
    """Mean over the batch and the K steps of each window of the squared error of the RK4 rollout.

    x0 [B, n], u [B, K, m], xs [B, K, n] (the states after each step), dts [B, K]. With
    ``weights`` [B, K, n] (1: a sample that counts, 0: a masked one) the masked coordinates
    drop out, and the sum of squares is over the weights' sum times n: the same mean where
    every weight is 1.
    """
    errors = multi_step_errors(model, x0, u, xs, dts, weights)
    if weights is None:
        return jnp.mean(jnp.sum(errors**2, axis=-1))
    return jnp.sum(errors**2) * xs.shape[-1] / jnp.maximum(jnp.sum(weights), 1)

"""Prediction metrics over whole datasets (paper section 6)."""

from __future__ import annotations

import concurrent.futures
import threading

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float

from .integrate import max_step_of, rk4_rollout, rk4_step, rk4_substeps
from .systems.base import AbstractPortHamiltonian


def _chunked(f, *xs):
    """``jax.vmap(f)`` over the leading axis, in chunks of about 64k state entries: whole
    datasets of large composites would otherwise build intermediates of (B, k, width)."""
    n = xs[0].shape[-1]
    return jax.lax.map(lambda a: f(*a), xs, batch_size=max(1, 65536 // max(n, 1)))


def one_step_predictions(
    model: AbstractPortHamiltonian, x: Float[Array, "B n"], u: Float[Array, "B m"], dt, max_step=None
):
    """RK4 from each x under u; ``dt`` is one step, or one per transition, [B]; with ``max_step``
    (per-transition steps only) a longer step in substeps (:func:`phctl.integrate.rk4_substeps`)."""
    if jnp.ndim(dt) == 0:
        return _chunked(lambda xi, ui: rk4_step(model.vector_field, xi, ui, dt), x, u)
    if max_step is not None:
        return _chunked(lambda xi, ui, di: rk4_substeps(model.vector_field, xi, ui, di, max_step), x, u, dt)
    return _chunked(lambda xi, ui, di: rk4_step(model.vector_field, xi, ui, di), x, u, dt)


def _mean(values, weights):
    """The mean, or with ``weights`` (1 for data, 0 for padding) the weighted mean."""
    return jnp.mean(values) if weights is None else jnp.sum(values * weights) / jnp.sum(weights)


@eqx.filter_jit
def one_step_error(model, states: Float[Array, "N S n"], controls: Float[Array, "N T m"], dt) -> Float[Array, ""]:
    """Mean over all transitions of ||RK4(x_t, u_t) - x_{t+1}||: the paper's prediction loss."""
    x, u, xn = flat_transitions(states, controls)
    pred = one_step_predictions(model, x, u, dt)
    return jnp.mean(jnp.linalg.norm(pred - xn, axis=-1))


def _spread(x, w, xp):
    """(mean, standard deviation) per coordinate of the rows of ``x`` [B, n] weighted by
    ``w`` [B]; the deviation 1 where a coordinate does not vary."""
    mean = xp.sum(x * w[:, None], 0) / xp.sum(w)
    s = xp.sqrt(xp.sum((x - mean) ** 2 * w[:, None], 0) / xp.sum(w))
    return mean, xp.where(s > 0, s, 1.0)


def _weighted_ratio(a, b, w, xp):
    """sum_i ||a_i|| w_i over sum_i ||b_i|| w_i."""
    return xp.sum(xp.linalg.norm(a, axis=-1) * w) / xp.maximum(
        xp.sum(xp.linalg.norm(b, axis=-1) * w), xp.finfo(a.dtype).tiny
    )


def one_step_share(pred, x, xn, weights=None):
    """The one-step error over the identity predictor's, each coordinate over its standard
    deviation among the transitions' first states ``x`` (1 where it does not vary): a share
    that is the same in any units of each coordinate and of time. ``weights`` (1 for data, 0
    for padding) leave the padding out. NumPy or JAX arrays alike."""
    xp = jnp if isinstance(pred, jax.Array) or isinstance(x, jax.Array) else np
    w = xp.ones(x.shape[0], x.dtype) if weights is None else weights
    _, s = _spread(x, w, xp)
    return _weighted_ratio((pred - xn) / s, (xn - x) / s, w, xp)


def one_step_figures(model, x, u, xn, dt):
    """(the mean one-step error, :func:`one_step_share`) of RK4 from each transition's first
    state ``x`` [B, n] under ``u`` [B, m] against ``xn`` [B, n]; ``dt`` one step or one per
    transition [B]. Traced into the caller's program."""
    pred = one_step_predictions(model, x, u, dt)
    return jnp.mean(jnp.linalg.norm(pred - xn, axis=-1)), one_step_share(pred, x, xn)


def rollout_share(predicted, states, valid=None):
    """The rollout error over the true states' spread, each coordinate over its standard
    deviation among the states t = 1..T: mean ||(x^_t - x_t) / s|| over mean ||(x_t - m) / s||
    (m the states' mean; s 1 where a coordinate does not vary). The same in any units (and any
    origin) of each coordinate and of time. ``valid`` [N, T] leaves out the padding."""
    xp = jnp if isinstance(predicted, jax.Array) or isinstance(states, jax.Array) else np
    n = states.shape[-1]
    x, p = states[:, 1:].reshape(-1, n), predicted[:, 1:].reshape(-1, n)
    w = xp.ones(x.shape[0], x.dtype) if valid is None else valid.reshape(-1).astype(x.dtype)
    mean, s = _spread(x, w, xp)
    return _weighted_ratio((p - x) / s, (x - mean) / s, w, xp)


def flat_transitions(states, controls):
    # Explicit sizes: reshape(-1, 0) is ambiguous for systems without inputs.
    N, T1, n = states.shape
    B = N * (T1 - 1)
    return states[:, :-1].reshape(B, n), controls.reshape(B, controls.shape[-1]), states[:, 1:].reshape(B, n)


def identity_one_step_error(states) -> Float[Array, ""]:
    """The same error for the predictor x[t+1] = x[t]: the scale to judge a model against."""
    return jnp.mean(jnp.linalg.norm(states[:, 1:] - states[:, :-1], axis=-1))


@eqx.filter_jit
def predict_trajectories(
    model, x0: Float[Array, "N n"], controls: Float[Array, "N T m"], dt
) -> Float[Array, "N T+1 n"]:
    return jax.vmap(lambda x, u: rk4_rollout(model.vector_field, x, u, dt))(x0, controls)


def rollout_error(predicted, states) -> Float[Array, ""]:
    """Mean Euclidean error over the predicted states t = 1..T."""
    return jnp.mean(jnp.linalg.norm(predicted[:, 1:] - states[:, 1:], axis=-1))


@eqx.filter_jit
def max_power_violation(model, states: Float[Array, "N S n"], controls: Float[Array, "N T m"]) -> Float[Array, ""]:
    """max over (x_t, u_t), t < T, of dH/dt - y^T u; <= 0 up to rounding for a PH model."""
    x, u, _ = flat_transitions(states, controls)
    return jnp.max(_chunked(model.power_violation, x, u))


# evaluate runs two programs, not one: the rollout, which also scores the prediction (the
# power violation at each step's first stage, from the grad H that stage computes anyway,
# and the rollout error), and the metrics on the data (the one-step error, which costs
# about as much as the rollout, and the identity predictor's). The data's metrics do not
# depend on the rollout, so a second thread compiles and runs them while the rollout runs:
# a rollout is a sequential scan that keeps one core busy, and XLA runs the two programs
# side by side. The predicted states are the bits of a plain rollout, and the data's
# metrics those of one program over everything (tests/test_rollout_scale.py).
# benchmarks/rollout_scale.py measures it.


# Measured data (HDF5 schema 2) bring a time step per transition, dt [N, T], and ragged
# trajectories a mask [N, T] of the transitions that are data: the means are then over the
# data alone, and the padding (zero steps) predicts nothing. Uniform, whole data take the
# paths with a scalar dt and no mask, as always.


@eqx.filter_jit
def rollout_program(model, states, controls, dt, count, mask=None, max_step=None):
    # Trajectories past ``count`` only pad the batch to a multiple of the devices; ``max_step``
    # (an array, or None) splits the longer steps of a recording with gaps (rk4_rollout).
    observe = model.vector_field_and_power_violation
    if jnp.ndim(dt) == 0:
        predicted, power = jax.vmap(lambda x, u: rk4_rollout(model.vector_field, x, u, dt, observe=observe))(
            states[:, 0], controls
        )
    else:
        predicted, power = jax.vmap(
            lambda x, u, d: rk4_rollout(model.vector_field, x, u, d, observe=observe, max_step=max_step)
        )(states[:, 0], controls, dt)
    predicted, power, states = predicted[:count], power[:count], states[:count]
    if mask is None:
        return predicted, {
            "rollout_error": rollout_error(predicted, states),
            "rollout_share": rollout_share(predicted, states),
            "max_power_violation": jnp.max(power),
        }
    valid = mask[:count]
    return predicted, {
        "rollout_error": _mean(jnp.linalg.norm(predicted[:, 1:] - states[:, 1:], axis=-1), valid),
        "rollout_share": rollout_share(predicted, states, valid > 0),
        "max_power_violation": jnp.max(jnp.where(valid, power, -jnp.inf)),
    }


@eqx.filter_jit
def _data_metrics(model, states, controls, dt, count, mask=None, max_step=None):
    states, controls = states[:count], controls[:count]
    x, u, xn = flat_transitions(states, controls)
    step = dt if jnp.ndim(dt) == 0 else dt[:count].reshape(-1)
    valid = None if mask is None else mask[:count]
    w = None if valid is None else valid.reshape(-1)
    pred = one_step_predictions(model, x, u, step, max_step)
    return {
        "one_step_error": _mean(jnp.linalg.norm(pred - xn, axis=-1), w),
        "one_step_share": one_step_share(pred, x, xn, w),
        "identity_one_step_error": identity_one_step_error(states)
        if w is None
        else _mean(jnp.linalg.norm(xn - x, axis=-1), w),
        "mean_state_norm": _mean(jnp.linalg.norm(states[:, 1:], axis=-1), valid),
    }


def _on_device(a):
    # jax.device_put, not jnp.asarray: JAX 0.10 compiles a small program for every shape
    # jnp.asarray lifts from NumPy (benchmarks/README.md, "Cold start").
    return a if isinstance(a, jax.Array) else jax.device_put(np.asarray(a))


def step_limit(dt, dtype) -> jax.Array | None:
    """:func:`rollout_program`'s ``max_step`` for steps ``dt`` (one, or one per transition):
    :func:`phctl.integrate.max_step_of` on the device, an array so that recordings with gaps
    share one program; None (every step whole) for one step or steps without a gap."""
    split = None if np.ndim(dt) == 0 else max_step_of(dt)
    return None if split is None else jax.device_put(np.asarray(split, dtype))


def evaluate(model, states, controls, dt, *, mesh=None, mask=None) -> tuple[dict[str, float], jnp.ndarray]:
    """All metrics of a model on a dataset, and its predicted trajectories.

    ``dt`` is one step, or one per transition [N, T] (data with sample times); ``mask``
    [N, T] marks the transitions that are data in ragged trajectories (the metrics
    leave the rest out). With a ``mesh`` (``phctl._runtime.parallel.device_mesh``) the rollouts
    are split across its devices by trajectory; the set is padded to a multiple of the
    device count with copies of the last trajectory, which no metric counts. Without
    one, the metrics on the data are computed in a second thread while the rollout runs.
    Where a step is longer than 1.5 times the data's median (a gap: dropped samples), the
    rollout and the one-step predictions take it in substeps no longer than that
    (:func:`phctl.integrate.max_step_of`); the training loss takes each step whole.
    """
    count = len(states)
    states, controls = _on_device(states), _on_device(controls)
    max_step = step_limit(dt, states.dtype)
    dt = jax.device_put(np.asarray(dt, states.dtype))
    weights = None if mask is None else jax.device_put(np.asarray(mask, states.dtype))
    if mesh is not None:
        from ._runtime.parallel import padded_count, replicated, split_leading

        pad = padded_count(count, mesh) - count
        per_trajectory = [states, controls] + ([dt] if dt.ndim else []) + ([weights] if weights is not None else [])
        padded = [jnp.concatenate([a, jnp.repeat(a[-1:], pad, axis=0)]) for a in per_trajectory]
        padded = list(jax.device_put(padded, split_leading(mesh)))
        states, controls = padded[0], padded[1]
        dt = padded[2] if dt.ndim else dt
        weights = padded[-1] if weights is not None else None
        model = replicated(mesh, model)
        on_data = _data_metrics(model, states, controls, dt, count, weights, max_step)
        predicted, on_prediction = rollout_program(model, states, controls, dt, count, weights, max_step)
        return _floats(on_data, on_prediction), predicted
    x64 = bool(jax.config.read("jax_enable_x64"))  # thread-local in JAX: the worker needs it too
    data_ready = threading.Event()

    def data_metrics():
        with jax.enable_x64(x64):
            try:
                _data_metrics.lower(model, states, controls, dt, count, weights, max_step).compile()
            finally:
                data_ready.set()
            return jax.block_until_ready(_data_metrics(model, states, controls, dt, count, weights, max_step))

    # The rollout is traced first and alone: tracing is Python, and two traces take turns on
    # the GIL. Its compilation (C++) overlaps the worker's trace and compilation, and it starts
    # running once both programs are compiled, beside the data's metrics, because a compilation
    # beside a running rollout is slowed by it (benchmarks/rollout_scale.py and its README
    # section give the timings). Each step is a no-op once the programs are cached.
    rollout_program.lower(model, states, controls, dt, count, weights, max_step)
    with concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="phctl-metrics") as pool:
        pending = pool.submit(data_metrics)
        rollout_program.lower(model, states, controls, dt, count, weights, max_step).compile()
        data_ready.wait()
        predicted, on_prediction = jax.block_until_ready(
            rollout_program(model, states, controls, dt, count, weights, max_step)
        )
        on_data = pending.result()
    return _floats(on_data, on_prediction), predicted


def _floats(*parts) -> dict[str, float]:
    # In name order, as one program's output dict came back (JAX flattens dicts sorted).
    return {k: float(v) for k, v in sorted(kv for part in parts for kv in part.items())}

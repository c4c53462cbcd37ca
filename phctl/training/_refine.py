"""Full-batch L-BFGS after Adam, validated, keeping the model of the lowest validation error."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, cast

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax

from ..models import PHNN, trainable_filter
from ._loop import check_finite
from ._losses import multi_step_loss, one_step_loss
from ._windows import Curriculum, Windows

REFINE_BLOCK = 25  # L-BFGS iterations between validations


def refine(
    model: PHNN,
    transitions,
    dt: float,
    iterations: int,
    validate: Callable[[PHNN], Any],
    *,
    patience: int = 4,
    on_block: Callable[[dict], None] | None = None,
) -> tuple[PHNN, dict]:
    """Full-batch L-BFGS (optax's, with its zoom line search) from ``model`` on the loss Adam
    minimised over all of ``transitions`` (x, u, x_next arrays, or :class:`Windows`), validated
    every REFINE_BLOCK iterations. Adam on minibatches stops short of the minimum its loss
    determines; a full-batch quasi-Newton method gets there, and then fits the data's noise,
    so the model of the lowest validation error is kept, and the run stops after ``patience``
    validations without improvement or ``iterations`` iterations.

    Returns (the kept model, {iterations, best_iteration, val_error_before, val_error_after}).
    """
    spec = trainable_filter(model)
    params, static = eqx.partition(model, spec)
    if isinstance(transitions, Curriculum):
        transitions = transitions.stages[-1][1]
    if isinstance(transitions, Windows):
        data, step = transitions, np.asarray(0.0, transitions.states.dtype)
    else:
        data = jax.device_put(tuple(transitions))
        step = np.asarray(dt, data[0].dtype)
    opt_state = _lbfgs_init(params)
    before = best_error = float(validate(model))
    best, best_iteration, done, since = params, 0, 0, 0
    while done < iterations and since < patience:
        n = min(REFINE_BLOCK, iterations - done)
        params, opt_state, losses = _lbfgs_block(params, static, opt_state, data, step, steps=n)
        done += n
        losses = np.asarray(losses)
        if not np.all(np.isfinite(losses)):
            break  # a line search that left the finite: the best model so far stands
        error = float(validate(cast(PHNN, eqx.combine(params, static))))
        if error < best_error:
            best, best_error, best_iteration, since = params, error, done, 0
        else:
            since += 1
        if on_block is not None:
            on_block({"step": done, "train_loss": float(losses[-1]), "val_error": error})
    kept = cast(PHNN, eqx.combine(best, static))
    check_finite(kept)
    record = {"iterations": done, "best_iteration": best_iteration, "val_error_before": before,
              "val_error_after": best_error}  # fmt: skip
    return kept, record


@eqx.filter_jit
def _lbfgs_init(params):
    # Strongly typed: optax's line-search state starts with weakly typed scalars, which its
    # updates return strongly typed, and the second block would compile again.
    state = optax.lbfgs().init(params)
    return jax.tree_util.tree_map(lambda a: jax.lax.convert_element_type(a, a.dtype), state)


@eqx.filter_jit
def _lbfgs_block(params, static, opt_state, data, dt, *, steps: int):
    """``steps`` L-BFGS iterations on the full-batch loss, in one program."""

    def loss(p):
        model = eqx.combine(p, static)
        if isinstance(data, Windows):
            return multi_step_loss(model, *data.draw(jnp.arange(data.count)))
        x, u, xn = data
        return one_step_loss(model, x, u, xn, dt)

    return lbfgs_steps(loss, params, opt_state, steps)


def lbfgs_steps(loss: Callable, params, state, steps: int):
    """``steps`` iterations of optax's L-BFGS on ``loss`` from ``params`` and its ``state``, as one
    scan (traced: inside a program): (the params, the state, the loss before each step)."""
    optimiser = optax.lbfgs()
    value_and_grad = optax.value_and_grad_from_state(loss)

    def step(carry, _):
        params, state = carry
        value, grad = value_and_grad(params, state=state)
        updates, state = optimiser.update(grad, state, params, value=value, grad=grad, value_fn=loss)
        return (optax.apply_updates(params, updates), state), value

    (params, state), values = jax.lax.scan(step, (params, state), None, length=steps)
    return params, state, values

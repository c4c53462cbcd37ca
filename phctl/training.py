"""Training a PHNN on the paper's one-step loss.

Steps run as compiled blocks (``lax.scan``) with the data resident on the device;
evaluation and progress happen only between blocks. Every random choice comes
from ``seed``: the minibatch of step s is drawn with ``fold_in(key, s)``, so the
result does not depend on the block size, and the same data, options and seed
give a bit-identical model.
"""

from __future__ import annotations

import dataclasses
from typing import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import optax

from .errors import InvalidInputError, NumericalError
from .integrate import rk4_step
from .phnn import PHNN, PHNNConfig, trainable_filter


@dataclasses.dataclass(frozen=True)
class TrainOptions:
    steps: int = 20_000
    batch_size: int = 32
    learning_rate: float = 1e-3
    seed: int = 0
    schedule: str = "cosine"  # decays from learning_rate to 0; "constant" is the paper's

    def __post_init__(self):
        if self.steps < 1:
            raise InvalidInputError(f"--steps must be >= 1, got {self.steps}")
        if self.batch_size < 1:
            raise InvalidInputError(f"--batch-size must be >= 1, got {self.batch_size}")
        if not self.learning_rate > 0:
            raise InvalidInputError(f"--lr must be > 0, got {self.learning_rate}")
        if self.schedule not in ("constant", "cosine"):
            raise InvalidInputError(f"--schedule must be 'constant' or 'cosine', got {self.schedule!r}")

    def optimiser(self):
        return make_optimiser(self.learning_rate, self.schedule, self.steps)

    def to_json(self) -> dict:
        return dataclasses.asdict(self)


@dataclasses.dataclass
class TrainResult:
    model: PHNN
    history: list[dict]  # one entry per block: step, train_loss, and test_error when evaluated


def make_optimiser(learning_rate: float, schedule: str, steps: int):
    lr = optax.cosine_decay_schedule(learning_rate, steps) if schedule == "cosine" else learning_rate
    return optax.adam(lr)


def one_step_loss(model, x, u, xn, dt):
    """Mean over the batch of the squared Euclidean error of the RK4 prediction."""
    pred = jax.vmap(lambda xi, ui: rk4_step(model.vector_field, xi, ui, dt))(x, u)
    return jnp.mean(jnp.sum((pred - xn) ** 2, axis=-1))


def init_model(config: PHNNConfig, seed: int, *, J=None) -> PHNN:
    init_key, _ = jax.random.split(jax.random.PRNGKey(seed))
    return PHNN(config, J=J, key=init_key)


def _batch_key(seed: int):
    return jax.random.split(jax.random.PRNGKey(seed))[1]


@eqx.filter_jit
def _run_block(params, static, opt_state, key, first_step, data, dt, *, optimiser_spec, steps, batch_size):
    # The optimiser is rebuilt from hashable settings so that compiled blocks are
    # reused across calls (an optax object would be a new static argument each time).
    optimiser = make_optimiser(*optimiser_spec)
    x, u, xn = data

    def step(carry, s):
        params, opt_state = carry
        idx = jax.random.randint(jax.random.fold_in(key, s), (batch_size,), 0, x.shape[0])
        loss, grads = jax.value_and_grad(
            lambda p: one_step_loss(eqx.combine(p, static), x[idx], u[idx], xn[idx], dt)
        )(params)
        updates, opt_state = optimiser.update(grads, opt_state, params)
        return (optax.apply_updates(params, updates), opt_state), loss

    (params, opt_state), losses = jax.lax.scan(step, (params, opt_state), first_step + jnp.arange(steps))
    return params, opt_state, jnp.mean(losses)


def train(
    model: PHNN,
    transitions,
    dt: float,
    options: TrainOptions,
    *,
    evaluate: Callable[[PHNN], float] | None = None,
    eval_every: int = 0,
    block_size: int = 1000,
    on_block: Callable[[dict], None] | None = None,
) -> TrainResult:
    """Adam on the one-step loss over ``transitions`` = (x, u, x_next) arrays.

    ``evaluate(model) -> float`` (a held-out error) runs every ``eval_every`` steps
    when that is > 0, and always at the end. ``on_block`` receives each history
    entry (for a progress display).
    """
    x, u, xn = (jnp.asarray(a) for a in transitions)
    if x.shape[0] == 0:
        raise InvalidInputError("training data hold no transitions")
    dt = jnp.asarray(dt, x.dtype)
    optimiser = options.optimiser()
    params, static = eqx.partition(model, trainable_filter(model))
    opt_state = optimiser.init(params)
    key = _batch_key(options.seed)
    block = min(block_size, eval_every) if eval_every > 0 else block_size
    history: list[dict] = []
    done = 0
    while done < options.steps:
        n = min(block, options.steps - done)
        params, opt_state, loss = _run_block(
            params, static, opt_state, key, jnp.asarray(done), (x, u, xn), dt,
            optimiser_spec=(options.learning_rate, options.schedule, options.steps), steps=n,
            batch_size=options.batch_size,
        )
        done += n
        loss = float(loss)
        if not jnp.isfinite(loss):
            raise NumericalError(
                f"training diverged: the loss became {loss} by step {done}; lower --lr, "
                "or rescale the data (float32 overflows above about 1e38)"
            )
        entry = {"step": done, "train_loss": loss}
        if evaluate is not None and ((eval_every > 0 and done % eval_every == 0) or done == options.steps):
            entry["test_error"] = float(evaluate(eqx.combine(params, static)))
        history.append(entry)
        if on_block is not None:
            on_block(entry)
    model = eqx.combine(params, static)
    leaves = jax.tree_util.tree_leaves(eqx.filter(model, eqx.is_inexact_array))
    if not all(bool(jnp.all(jnp.isfinite(leaf))) for leaf in leaves):
        raise NumericalError("training diverged: the model's parameters are not finite; lower --lr")
    return TrainResult(model=model, history=history)

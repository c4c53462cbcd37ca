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
import numpy as np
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
    history: list[dict]  # every LOG_EVERY steps (and eval point): step, train_loss, test_error if evaluated


@dataclasses.dataclass
class TrainState:
    """Where training stands after ``step`` steps: enough to continue bit-identically."""

    params: PHNN  # the trainable leaves (eqx.partition of the model)
    opt_state: object
    step: int
    history: list[dict]
    pending_losses: list[float]  # per-step losses since the last history entry


LOG_EVERY = 1000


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
    return params, opt_state, losses


def initial_state(model: PHNN, options: TrainOptions, trainable=None) -> TrainState:
    params, _ = eqx.partition(model, trainable_filter(model) if trainable is None else trainable)
    return TrainState(params, options.optimiser().init(params), 0, [], [])


def train(
    model: PHNN,
    transitions,
    dt: float,
    options: TrainOptions,
    *,
    evaluate: Callable[[PHNN], float] | None = None,
    eval_every: int = 0,
    block_size: int = LOG_EVERY,
    on_block: Callable[[dict], None] | None = None,
    resume: TrainState | None = None,
    checkpoint_every: int = 0,
    on_checkpoint: Callable[[TrainState], None] | None = None,
    trainable=None,
) -> TrainResult:
    """Adam on the one-step loss over ``transitions`` = (x, u, x_next) arrays.

    ``evaluate(model) -> float`` (a held-out error) runs every ``eval_every`` steps
    when that is > 0, and always at the end. ``on_block`` receives a progress dict
    after each compiled block. ``on_checkpoint`` receives the state every
    ``checkpoint_every`` steps; passing such a state as ``resume`` continues to
    exactly the model an uninterrupted run gives (blocks, checkpoints and logging
    never change what is computed: the batch of step s depends on s alone).
    ``trainable`` is a filter spec of the leaves to optimise (default: a PHNN's all
    but J); the rest stay frozen, e.g. the submodels when fitting a coupling.
    """
    x, u, xn = (jnp.asarray(a) for a in transitions)
    if x.shape[0] == 0:
        raise InvalidInputError("training data hold no transitions")
    dt = jnp.asarray(dt, x.dtype)
    spec_tree = trainable_filter(model) if trainable is None else trainable
    _, static = eqx.partition(model, spec_tree)
    state = resume if resume is not None else initial_state(model, options, spec_tree)
    params, opt_state, done = state.params, state.opt_state, state.step
    history, pending = list(state.history), list(state.pending_losses)
    key = _batch_key(options.seed)
    spec = (options.learning_rate, options.schedule, options.steps)

    def next_boundary(step: int) -> int:
        """The nearest step > ``step`` where a block must end (log, eval, checkpoint, or the end)."""
        ends = [options.steps, (step // block_size + 1) * block_size, (step // LOG_EVERY + 1) * LOG_EVERY]
        for every in (eval_every, checkpoint_every):
            if every > 0:
                ends.append((step // every + 1) * every)
        return min(ends)

    while done < options.steps:
        n = next_boundary(done) - done
        params, opt_state, losses = _run_block(
            params, static, opt_state, key, jnp.asarray(done), (x, u, xn), dt,
            optimiser_spec=spec, steps=n, batch_size=options.batch_size,
        )
        done += n
        losses = np.asarray(losses, np.float64)
        if not np.all(np.isfinite(losses)):
            raise NumericalError(
                f"training diverged: the loss became {losses[~np.isfinite(losses)][0]} by step {done}; "
                "lower --lr, or rescale the data (float32 overflows above about 1e38)"
            )
        pending.extend(losses.tolist())
        progress = {"step": done, "train_loss": float(losses.mean())}
        evaluated = evaluate is not None and ((eval_every > 0 and done % eval_every == 0) or done == options.steps)
        if done % LOG_EVERY == 0 or done == options.steps or evaluated:
            entry = {"step": done, "train_loss": float(np.mean(pending))}
            pending = []
            if evaluated:
                entry["test_error"] = progress["test_error"] = float(evaluate(eqx.combine(params, static)))
            history.append(entry)
        if on_block is not None:
            on_block(progress)
        if on_checkpoint is not None and checkpoint_every > 0 and done % checkpoint_every == 0 and done < options.steps:
            on_checkpoint(TrainState(params, opt_state, done, list(history), list(pending)))
    model = eqx.combine(params, static)
    leaves = jax.tree_util.tree_leaves(eqx.filter(model, eqx.is_inexact_array))
    if not all(bool(jnp.all(jnp.isfinite(leaf))) for leaf in leaves):
        raise NumericalError("training diverged: the model's parameters are not finite; lower --lr")
    return TrainResult(model=model, history=history)

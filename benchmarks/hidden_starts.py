"""How to estimate the hidden start of each training window: phctl's encoder against free
start parameters per window (multiple shooting with the hidden starts as unknowns).

Same model (``--hidden 1``, canonical J, no linear start so that only the start's estimate
differs), same data, steps, minibatches and learning rate; Adam on the K-step loss of the
measured coordinate. The free starts are one parameter per window (and hidden coordinate),
started at 0, each updated when its window is drawn. Both models are then judged as
``phctl rollout`` judges them, on a validation record driven by another multisine: each
start estimated from the first 16 samples by Gauss-Newton, from the encoder's estimate (the
encoder) or from 0 (the free starts: their model has no encoder to ask), and the simulation
RMS of the measured coordinate over the whole record.

    PYTHONPATH=. python benchmarks/hidden_starts.py [--steps 2000] [--plant msd|duffing]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from helpers.hidden_plants import duffing, msd  # noqa: E402

from phctl.integrate import rk4_rollout  # noqa: E402
from phctl.models import ModelForm, trainable_filter  # noqa: E402
from phctl.training import init_model, make_windows, multi_step_loss, simulate_hidden  # noqa: E402


def train(model, windows, mode: str, steps: int, lr: float, batch: int, seed: int):
    params, static = eqx.partition(model, trainable_filter(model))
    x0, u, xs, dts = windows.draw(jnp.arange(windows.count))
    starts = jnp.zeros((windows.count, model.hidden))
    optimiser = optax.adam(optax.cosine_decay_schedule(lr, steps))
    state = optimiser.init((params, starts))

    def loss(trainable, idx):
        p, s = trainable
        m = eqx.combine(p, static)
        if mode == "encoder":
            return multi_step_loss(m, x0[idx], u[idx], xs[idx], dts[idx])
        full = jnp.concatenate([x0[idx], s[idx]], axis=1)
        pred = jax.vmap(lambda a, b, c: rk4_rollout(m.vector_field, a, b, c)[1:, : xs.shape[-1]])(
            full, u[idx], dts[idx]
        )
        return jnp.mean(jnp.sum((pred - xs[idx]) ** 2, axis=-1))

    @jax.jit
    def run(trainable, state):
        def step(carry, k):
            trainable, state = carry
            idx = jax.random.randint(jax.random.fold_in(jax.random.PRNGKey(seed), k), (batch,), 0, windows.count)
            value, grads = jax.value_and_grad(loss)(trainable, idx)
            updates, state = optimiser.update(grads, state, trainable)
            return (optax.apply_updates(trainable, updates), state), value

        return jax.lax.scan(step, (trainable, state), jnp.arange(steps))

    (trainable, _), losses = run((params, starts), state)
    model = eqx.combine(trainable[0], static)
    if mode == "free":  # no encoder: the rollout's Gauss-Newton starts from 0
        model = eqx.tree_at(
            lambda m: (m.encoder_weight, m.encoder_net.layers[-1].weight, m.encoder_net.layers[-1].bias),
            model,
            (
                jnp.zeros_like(model.encoder_weight),
                jnp.zeros_like(model.encoder_net.layers[-1].weight),
                jnp.zeros_like(model.encoder_net.layers[-1].bias),
            ),
        )
    return model, float(np.mean(np.asarray(losses)[-100:]))


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--steps", type=int, default=2000)
    parser.add_argument("--horizon", type=int, default=32)
    parser.add_argument("--plant", default="msd")
    parser.add_argument("--lr", type=float, default=3e-3)
    args = parser.parse_args()
    make = {"msd": lambda s: msd(T=400, seed=s), "duffing": lambda s: duffing(T=1024, seed=s)}[args.plant]
    est, val = make(0), make(1)
    states = est.measured[None].astype(np.float32)
    controls = est.controls[None].astype(np.float32)
    steps = np.full((1, len(est.controls)), est.dt, np.float32)
    windows = make_windows(states, controls, steps, None, args.horizon)
    config = ModelForm(hidden=1, width=16, quadratic=False).config(1, 1)
    vs = jnp.asarray(val.measured[None], jnp.float32)
    vu = jnp.asarray(val.controls[None], jnp.float32)
    vd = jnp.full((1, len(val.controls)), val.dt, jnp.float32)
    print(f"{args.plant}: {windows.count} windows of {args.horizon} steps, {args.steps} Adam steps, lr {args.lr}")
    print("| hidden start in training | train loss (last 100 steps) | validation simulation RMS | train time |")
    print("| --- | ---: | ---: | ---: |")
    for mode in ("encoder", "free"):
        model = init_model(config, 0)
        begun = time.perf_counter()
        model, loss = train(model, windows, mode, args.steps, args.lr, 32, 0)
        seconds = time.perf_counter() - begun
        predicted = np.asarray(simulate_hidden(model, vs, vu, vd))[0, :, 0]
        rms = float(np.sqrt(np.mean((predicted - val.measured[:, 0]) ** 2)))
        label = "encoder (phctl)" if mode == "encoder" else "free parameters per window"
        print(f"| {label} | {loss:.3g} | {rms:.4f} | {seconds:.0f} s |")


if __name__ == "__main__":
    main()

"""Training speed of one submodel at the paper's settings (20,000 steps, batch 32).

Prints a table: the end-to-end `phctl train` wall time (a fresh process: imports,
data loading, compilation and training), and steps/s of phctl's compiled blocks
against a Python loop around a jitted Equinox step, measured in the same run.

    python benchmarks/train_speed.py [--data sample_data/smd1_train.h5] [--loop-steps 2000]
"""

from __future__ import annotations

import argparse
import subprocess
import sys
import tempfile
import time


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", default="sample_data/smd1_train.h5")
    ap.add_argument("--loop-steps", type=int, default=2000)
    args = ap.parse_args()

    import equinox as eqx
    import jax
    import jax.numpy as jnp
    import numpy as np

    from phctl.io.hdf5 import read_trajectories
    from phctl.phnn import PHNNConfig, trainable_filter
    from phctl.training import TrainOptions, _batch_key, init_model, one_step_loss, train

    data = read_trajectories(args.data)
    x, u, xn = (jnp.asarray(a, jnp.float32) for a in data.transitions())
    config = PHNNConfig(data.state_dim, data.control_dim)
    dt = jnp.float32(data.dt)

    # phctl's compiled blocks: time after a warm-up run has compiled them.
    options = TrainOptions(steps=20_000)
    train(init_model(config, 0), (x, u, xn), data.dt, options)  # compiles the blocks
    t0 = time.perf_counter()
    train(init_model(config, 0), (x, u, xn), data.dt, options)
    scan_rate = options.steps / (time.perf_counter() - t0)

    # The reference: a Python loop around one jitted Equinox step.
    model = init_model(config, 0)
    optimiser = options.optimiser()
    params, static = eqx.partition(model, trainable_filter(model))
    opt_state = optimiser.init(params)
    key = _batch_key(0)

    @eqx.filter_jit
    def step(params, opt_state, s):
        idx = jax.random.randint(jax.random.fold_in(key, s), (32,), 0, x.shape[0])
        loss, grads = jax.value_and_grad(
            lambda p: one_step_loss(eqx.combine(p, static), x[idx], u[idx], xn[idx], dt))(params)
        updates, opt_state = optimiser.update(grads, opt_state, params)
        return eqx.apply_updates(params, updates), opt_state, loss

    params, opt_state, loss = step(params, opt_state, jnp.asarray(0))
    loss.block_until_ready()
    t0 = time.perf_counter()
    for s in range(1, args.loop_steps + 1):
        params, opt_state, loss = step(params, opt_state, jnp.asarray(s))
    loss.block_until_ready()
    loop_rate = args.loop_steps / (time.perf_counter() - t0)

    with tempfile.TemporaryDirectory() as store:
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "phctl", "train", "--data", args.data, "--store", store, "-q"],
                       check=True, capture_output=True)
        end_to_end = time.perf_counter() - t0

    print(f"{'measure':<52} {'value':>12}")
    print(f"{'phctl train, 20000 steps, end to end (s)':<52} {end_to_end:>12.1f}")
    print(f"{'compiled lax.scan blocks (steps/s)':<52} {scan_rate:>12.0f}")
    print(f"{'Python loop of a jitted Equinox step (steps/s)':<52} {loop_rate:>12.0f}")
    print(f"{'speed-up':<52} {scan_rate / loop_rate:>11.1f}x")
    print(f"machine: {jax.devices()[0].device_kind}, {jax.device_count()} device(s), jax {jax.__version__}, "
          f"{np.__name__} {np.__version__}")


if __name__ == "__main__":
    main()

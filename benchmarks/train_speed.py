"""Training speed of one submodel at the paper's settings (20,000 steps, batch 32).

Prints a table: the end-to-end `phctl train` wall time (a fresh process: imports,
data loading, compilation and training), steps/s of phctl's compiled blocks
against a Python loop around a jitted step, measured in the same run, the FLOPs
of one step from XLA's cost analysis with the achieved FLOP/s against an estimate
of the CPU's peak, and throughput against the batch size.

The in-process measurements run on XLA's CPU threads as ``phctl train`` does at
batch 32 (one thread; ``phctl.parallel.request_one_thread_for_small_steps``), the
Python loops included, so the speed-ups compare like with like; ``--pool`` keeps
the default pool instead (one thread per core). ``benchmarks/cpu_threads.py``
compares the two for each batch size.

    python benchmarks/train_speed.py [--data sample_data/smd1_train.h5] [--loop-steps 2000] [--batch-sizes 32,256,2048]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", default="sample_data/smd1_train.h5")
    ap.add_argument("--loop-steps", type=int, default=2000)
    ap.add_argument("--batch-sizes", default="32,256,2048")
    ap.add_argument("--pool", action="store_true", help="XLA's default CPU thread pool instead of phctl's choice")
    args = ap.parse_args()

    if not args.pool:
        from phctl.parallel import request_one_thread_for_small_steps

        request_one_thread_for_small_steps(32)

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

    @jax.jit
    def step(params, opt_state, s):
        idx = jax.random.randint(jax.random.fold_in(key, s), (32,), 0, x.shape[0])
        loss, grads = jax.value_and_grad(
            lambda p: one_step_loss(eqx.combine(p, static), x[idx], u[idx], xn[idx], dt))(params)
        updates, opt_state = optimiser.update(grads, opt_state, params)
        return eqx.apply_updates(params, updates), opt_state, loss

    # XLA's own count of the floating-point work in one compiled step (batch 32).
    cost = step.lower(params, opt_state, jnp.asarray(0)).compile().cost_analysis()
    flops_per_step = float((cost[0] if isinstance(cost, list) else cost).get("flops", float("nan")))
    def loop_rate_of(fn):
        p, o, loss = fn(params, opt_state, jnp.asarray(0))
        loss.block_until_ready()
        t0 = time.perf_counter()
        for k in range(1, args.loop_steps + 1):
            p, o, loss = fn(p, o, jnp.asarray(k))
        loss.block_until_ready()
        return args.loop_steps / (time.perf_counter() - t0)

    loop_rate = loop_rate_of(eqx.filter_jit(step.__wrapped__))  # Equinox's own jit wrapper
    jax_loop_rate = loop_rate_of(step)  # plain jax.jit: less dispatch overhead per call

    sweep = []
    for b in (int(v) for v in args.batch_sizes.split(",")):
        opts = TrainOptions(steps=2000, batch_size=b)
        train(init_model(config, 0), (x, u, xn), data.dt, opts)  # compile
        t0 = time.perf_counter()
        train(init_model(config, 0), (x, u, xn), data.dt, opts)
        sweep.append((b, opts.steps / (time.perf_counter() - t0)))

    with tempfile.TemporaryDirectory() as store:
        t0 = time.perf_counter()
        subprocess.run([sys.executable, "-m", "phctl", "train", "--data", args.data, "--store", store, "-q"],
                       check=True, capture_output=True,
                       env={**os.environ, "PHCTL_COMPILATION_CACHE": "off"})  # compiles, as a first run does
        end_to_end = time.perf_counter() - t0

    print(f"{'measure':<52} {'value':>12}")
    print(f"{'phctl train, 20000 steps, end to end (s)':<52} {end_to_end:>12.1f}")
    print(f"{'compiled lax.scan blocks (steps/s)':<52} {scan_rate:>12.0f}")
    print(f"{'Python loop of an eqx.filter_jit step (steps/s)':<52} {loop_rate:>12.0f}")
    print(f"{'Python loop of a jax.jit step (steps/s)':<52} {jax_loop_rate:>12.0f}")
    print(f"{'speed-up over the eqx.filter_jit loop':<52} {scan_rate / loop_rate:>11.1f}x")
    print(f"{'speed-up over the jax.jit loop':<52} {scan_rate / jax_loop_rate:>11.1f}x")
    mhz = _cpu_mhz()
    print(f"{'FLOPs per step (XLA cost analysis, batch 32)':<52} {flops_per_step:>12.3g}")
    print(f"{'achieved GFLOP/s in compiled blocks':<52} {flops_per_step * scan_rate / 1e9:>12.2f}")
    if mhz:
        peak = (os.cpu_count() or 1) * mhz * 1e6 * 64 / 1e9  # two AVX-512 FMA units, float32
        print(f"{'CPU peak estimate, GFLOP/s (cores x MHz x 64)':<52} {peak:>12.0f}")
    print()
    print(f"threads: {'the default pool' if args.pool else 'one (as phctl trains batch 32)'}")
    print(f"{'batch size':>10} {'steps/s':>10} {'transitions/s':>14}")
    for b, rate in sweep:
        print(f"{b:>10} {rate:>10.0f} {b * rate:>14.0f}")
    print(f"machine: {jax.devices()[0].device_kind}, {jax.device_count()} device(s), jax {jax.__version__}, "
          f"{np.__name__} {np.__version__}")


def _cpu_mhz() -> float | None:
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("cpu MHz"):
                return float(line.split(":")[1])
    except OSError:
        pass
    return None


if __name__ == "__main__":
    main()

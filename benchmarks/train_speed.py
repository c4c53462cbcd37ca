"""Training speed of one submodel at the paper's settings (20,000 steps, batch 32).

Prints a table: the end-to-end `phctl train` wall time (a fresh process: imports,
data loading, compilation and training), steps/s of phctl's compiled blocks
against a Python loop around a jitted step, the FLOPs of one step from XLA's cost
analysis with the achieved FLOP/s against an estimate of the CPU's peak, and
throughput against the batch size.

XLA's CPU thread count is fixed when JAX starts, so every in-process measurement
runs twice, in two fresh processes: on one thread (what ``phctl train`` uses for
such small steps, ``phctl._runtime.parallel.request_one_thread_for_small_steps``) and on the
default pool of one thread per core. The headline speed-up is phctl's blocks, as
phctl runs them, over the faster of the two for each loop.

    python benchmarks/train_speed.py [--data sample_data/smd1_train.h5] [--loop-steps 2000] [--batch-sizes 32,256,2048]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

from timing import PHCTL, best_of, process_env, process_seconds


def measure(args) -> dict:
    """Every in-process measurement, on the thread setting this process started with."""
    import equinox as eqx
    import jax
    import jax.numpy as jnp

    from phctl.io.hdf5 import read_trajectories
    from phctl.models import PHNNConfig, trainable_filter
    from phctl.training import TrainOptions, fit, init_model, one_step_loss
    from phctl.training._loop import _batch_key

    data = read_trajectories(args.data)
    x, u, xn = (jnp.asarray(a, jnp.float32) for a in data.transitions())
    config = PHNNConfig(data.state_dim, data.control_dim)
    dt = jnp.float32(data.dt)

    # phctl's compiled blocks: time after a warm-up run has compiled them.
    options = TrainOptions(steps=20_000)
    scan_s, _ = best_of(lambda: fit(init_model(config, 0), (x, u, xn), data.dt, options).model, 1, warmup=1)
    scan_rate = options.steps / scan_s

    # The reference: a Python loop around one jitted Equinox step.
    model = init_model(config, 0)
    optimiser = options.optimiser()
    params, static = eqx.partition(model, trainable_filter(model))
    opt_state = optimiser.init(params)
    key = _batch_key(0)

    @jax.jit
    def step(params, opt_state, s):
        idx = jax.random.randint(jax.random.fold_in(key, s), (32,), 0, x.shape[0])
        loss, grads = jax.value_and_grad(lambda p: one_step_loss(eqx.combine(p, static), x[idx], u[idx], xn[idx], dt))(
            params
        )
        updates, opt_state = optimiser.update(grads, opt_state, params)
        return eqx.apply_updates(params, updates), opt_state, loss

    # XLA's own count of the floating-point work in one compiled step (batch 32).
    cost = step.lower(params, opt_state, jnp.asarray(0)).compile().cost_analysis()
    flops_per_step = float((cost[0] if isinstance(cost, list) else cost).get("flops", float("nan")))

    def loop_rate_of(fn):
        first = jax.block_until_ready(fn(params, opt_state, jnp.asarray(0)))  # compiles

        def loop():
            p, o, loss = first
            for k in range(1, args.loop_steps + 1):
                p, o, loss = fn(p, o, jnp.asarray(k))
            return loss

        return args.loop_steps / best_of(loop, 1)[0]

    sweep = {}
    for b in (int(v) for v in args.batch_sizes.split(",")):
        opts = TrainOptions(steps=2000, batch_size=b)
        t, _ = best_of(lambda o=opts: fit(init_model(config, 0), (x, u, xn), data.dt, o).model, 1, warmup=1)
        sweep[b] = opts.steps / t
    return {
        "scan": scan_rate,
        "filter_jit": loop_rate_of(eqx.filter_jit(step.__wrapped__)),  # Equinox's own jit wrapper
        "jit": loop_rate_of(step),  # plain jax.jit: less dispatch overhead per call
        "flops": flops_per_step,
        "sweep": sweep,
        "machine": f"{jax.devices()[0].device_kind}, jax {jax.__version__}",
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--data", default="sample_data/smd1_train.h5")
    ap.add_argument("--loop-steps", type=int, default=2000)
    ap.add_argument("--batch-sizes", default="32,256,2048")
    ap.add_argument("--worker", choices=("one", "pool"), help=argparse.SUPPRESS)
    args = ap.parse_args()

    if args.worker:
        if args.worker == "one":
            from phctl._runtime.parallel import request_one_thread_for_small_steps

            request_one_thread_for_small_steps(32)
        print(json.dumps(measure(args)))
        return

    # XLA's default pool, and the compilation cache off: every process compiles, as a first run does.
    env = {"PJRT_NPROC": None, "NPROC": None}
    forwarded = ["--data", args.data, "--loop-steps", str(args.loop_steps), "--batch-sizes", args.batch_sizes]
    runs = {}
    for worker in ("one", "pool"):
        out = subprocess.run(
            [sys.executable, __file__, *forwarded, "--worker", worker],
            env=process_env(env),
            check=True,
            capture_output=True,
            text=True,
        ).stdout
        runs[worker] = json.loads(out.strip().splitlines()[-1])
    end_to_end = process_seconds(lambda store: [*PHCTL, "train", "--data", args.data, "--store", store, "-q"], env=env)

    one, pool = runs["one"], runs["pool"]
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1
    print(f"{'measure (steps/s unless said)':<52} {'1 thread':>10} {f'{cores} threads':>10}")
    print(f"{'phctl train, 20000 steps, end to end (s)':<52} {end_to_end:>10.1f} {'':>10}")
    for key, label in (
        ("scan", "compiled lax.scan blocks"),
        ("filter_jit", "Python loop of an eqx.filter_jit step"),
        ("jit", "Python loop of a jax.jit step"),
    ):
        print(f"{label:<52} {one[key]:>10.0f} {pool[key]:>10.0f}")
    best_filter_jit, best_jit = max(one["filter_jit"], pool["filter_jit"]), max(one["jit"], pool["jit"])
    print(
        f"{'speed-up of phctl (1 thread) over the faster eqx.filter_jit loop':<64} {one['scan'] / best_filter_jit:>8.1f}x"
    )
    print(f"{'speed-up of phctl (1 thread) over the faster jax.jit loop':<64} {one['scan'] / best_jit:>8.1f}x")
    flops = one["flops"]
    print(f"{'FLOPs per step (XLA cost analysis, batch 32)':<52} {flops:>10.3g}")
    print(
        f"{'achieved GFLOP/s in compiled blocks':<52} {flops * one['scan'] / 1e9:>10.2f} {flops * pool['scan'] / 1e9:>10.2f}"
    )
    mhz = _cpu_mhz()
    if mhz:
        peak = cores * mhz * 1e6 * 64 / 1e9  # two AVX-512 FMA units, float32
        print(f"{'CPU peak estimate, GFLOP/s (cores x MHz x 64)':<52} {peak:>10.0f}")
    print()
    print("phctl's blocks, 2,000 steps per call (phctl uses one thread up to 1,024 rows per step)")
    print(f"{'batch size':>10} {'steps/s, 1 thread':>18} {f'{cores} threads':>10} {'transitions/s, best':>20}")
    for b in one["sweep"]:
        r1, rp = one["sweep"][b], pool["sweep"][b]
        print(f"{b:>10} {r1:>18.0f} {rp:>10.0f} {int(b) * max(r1, rp):>20.0f}")
    print(f"machine: {one['machine']}, {cores} cores")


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

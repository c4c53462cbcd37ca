"""Rollout time of chain composites against the number of subsystems.

    python benchmarks/composite_scaling.py [--steps 1000] [--trajectories 1] [--sizes 10,100,1000]

Chains of k subsystems built from two distinct PHNN submodels (k - 1 copies of one,
then the other, as in the paper's ten-subsystem experiment), composed with the
sparse chain coupling. Times one compiled rollout (after a warm-up call has
compiled it), so compilation is excluded; prints the growth ratios.
"""

from __future__ import annotations

import argparse
import functools

import jax
import jax.numpy as jnp
import numpy as np
from timing import best_of

from phctl.metrics import predict_trajectories
from phctl.models import PHNNConfig
from phctl.systems import Composite, chain_coupling
from phctl.training import init_model


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--trajectories", type=int, default=1)
    ap.add_argument("--sizes", default="10,100,1000")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    a, b = init_model(PHNNConfig(2, 1), 0), init_model(PHNNConfig(2, 1), 1)
    rng = np.random.default_rng(0)
    rows = []
    for k in map(int, args.sizes.split(",")):
        model = Composite([a] * (k - 1) + [b], chain_coupling(k, sparse=True))
        x0 = jnp.asarray(rng.uniform(-1, 1, (args.trajectories, 2 * k)), jnp.float32)
        u = jnp.asarray(rng.uniform(-1, 1, (args.trajectories, args.steps, k)), jnp.float32)
        dt = jnp.float32(0.01)
        rollout = functools.partial(predict_trajectories, model, x0, u, dt)
        compile_s, _ = best_of(rollout, 1)  # the first call, which compiles
        best, _ = best_of(rollout, args.repeats)
        rows.append((k, compile_s, best))
    print(f"{'subsystems':>10} {'first call (s)':>15} {'rollout (s)':>12} {'vs previous':>12}")
    for i, (k, c, t) in enumerate(rows):
        ratio = f"{t / rows[i - 1][2]:.1f}x" if i else ""
        print(f"{k:>10} {c:>15.2f} {t:>12.3f} {ratio:>12}")
    print(
        f"{args.trajectories} trajectory(ies) x {args.steps} RK4 steps, float32, best of {args.repeats}; "
        f"{jax.devices()[0].device_kind}, jax {jax.__version__}"
    )


if __name__ == "__main__":
    main()

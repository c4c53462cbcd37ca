"""Where `--mass configuration`'s train time goes, against `--mass diagonal`, in one process.

The arm of benchmarks/linkages.py (scipy's two-link arm, 16 runs of 2 s at 100 Hz, 12-bit
encoders, velocity noise 0.01). For each variant, `workflows.train` with `--steps STEPS` twice
in one process: the first compiles every program (cold), the second finds them compiled (warm,
as a second `phctl train` of the same shapes with the persistent compilation cache, less the
cache's reads). Each run's time splits into the steps loop (`TrainResult.seconds`: Adam's
compiled blocks, with their compilation when cold) and the rest (reading the data, the linear
start with its Levenberg-Marquardt, the figures and the store). Then, alone, one compiled
`jax.value_and_grad` of the one-step RK4 loss of a 256-transition batch: its compile time and
the median of 30 calls.

    python benchmarks/linkage_speed.py [--steps 3000] [--variants diagonal,configuration,configuration+identity]

A variant MASS@WIDTH trains its networks WIDTH wide (configuration@64), MASS:MASS_FEATURES gives M(q)'s
network MASS_FEATURES features (`--mass-features`; configuration:0 is the MLP of before it).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from helpers.two_link import Arm, Sensors, recording, write  # noqa: E402


def form_of(variant: str):
    """``MASS[+identity][@WIDTH][:MASS_FEATURES]``: the mass, the known input map, the networks'
    width, M(q)'s network's."""
    from phctl.models import ModelForm

    variant, _, mass_features = variant.partition(":")
    variant, _, width = variant.partition("@")
    mass, _, known = variant.partition("+")
    return ModelForm(velocities=True, mass=mass, periodic="0,1", input_map="identity" if known else None,  # type: ignore[arg-type]
                     width=int(width) if width else None, mass_features=int(mass_features) if mass_features else None)  # fmt: skip


def _name(variant: str) -> str:
    return variant.replace("+", "-").replace("@", "-w").replace(":", "-m")


def gradient_timing(model, x, u, xn, dt) -> tuple[float, float]:
    """(compile s, median call s) of the one-step loss's value and gradient on one batch."""
    import equinox as eqx
    import jax

    import phctl.training

    params, static = eqx.partition(model, eqx.is_inexact_array)

    @jax.jit
    def grad(p, x, u, xn):
        return jax.value_and_grad(lambda p: phctl.training.one_step_loss(eqx.combine(p, static), x, u, xn, dt))(p)

    start = time.perf_counter()
    compiled = grad.lower(params, x, u, xn).compile()
    compile_s = time.perf_counter() - start
    times = []
    for _ in range(30):
        start = time.perf_counter()
        jax.block_until_ready(compiled(params, x, u, xn))
        times.append(time.perf_counter() - start)
    return compile_s, float(np.median(times))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--variants", default="diagonal,configuration,configuration+identity")
    args = parser.parse_args()
    import jax.numpy as jnp

    import phctl
    from phctl import workflows

    work, dt = Path(tempfile.mkdtemp(prefix="phctl-linkage-speed-")), 0.01
    x, u, _ = recording(Arm(), 16, 200, dt, seed=0, sensors=Sensors(velocity_noise=0.01))
    write(work / "arm.h5", x, u, dt)
    rng = np.random.default_rng(0)
    pick = rng.integers(0, 16 * 200, 256)
    xb = jnp.asarray(x[:, :-1].reshape(-1, 4)[pick], jnp.float32)
    ub = jnp.asarray(u.reshape(-1, 2)[pick], jnp.float32)
    xnb = jnp.asarray(x[:, 1:].reshape(-1, 4)[pick], jnp.float32)
    rows = []
    for variant in args.variants.split(","):
        row: dict = {"variant": variant}
        for run in ("cold", "warm"):
            name = f"{_name(variant)}-{run}"
            start = time.perf_counter()
            result = workflows.train(work / "arm.h5", form=form_of(variant), options=phctl.TrainOptions(steps=args.steps),
                                     name=name, store=work / "store")  # fmt: skip
            total = time.perf_counter() - start
            row[f"{run}_total"], row[f"{run}_loop"], row[f"{run}_rest"] = total, result.seconds, total - result.seconds
        st = phctl.Store(work / "store")
        model = phctl.load_model(st, st.resolve(f"{_name(variant)}-warm"))
        row["grad_compile"], row["grad_call"] = gradient_timing(model, xb, ub, xnb, dt)
        rows.append(row)
        print(json.dumps(row), flush=True)
    base = rows[0]
    print(
        "\n| variant | cold total s | cold loop s | cold rest s | warm total s | warm loop s | warm rest s "
        "| grad compile s | grad call ms | cold ratio | warm ratio |\n|" + " --- |" * 11
    )
    for r in rows:
        print(
            f"| {r['variant']} | {r['cold_total']:.1f} | {r['cold_loop']:.1f} | {r['cold_rest']:.1f} "
            f"| {r['warm_total']:.1f} | {r['warm_loop']:.1f} | {r['warm_rest']:.1f} | {r['grad_compile']:.1f} "
            f"| {1000 * r['grad_call']:.2f} | {r['cold_total'] / base['cold_total']:.2f} "
            f"| {r['warm_total'] / base['warm_total']:.2f} |"
        )


if __name__ == "__main__":
    main()

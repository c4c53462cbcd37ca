"""What --x64 costs: training, fitting C and a rollout in float32 against float64.

    python benchmarks/x64_cost.py [--steps 2000] [--repeats 3] [--cli-steps 20000]

On the paper's setup in sample_data/, for each precision (float64 under
``jax.enable_x64``, as ``--x64`` does it): train both submodels for --steps steps
with phctl.training.fit, fit C from 4 transitions of composite_train.h5 (rk4),
and roll the known-C composite out over composite_test.h5. Times are the best of
--repeats runs after a first, compiling one (the fit's Gauss-Newton step is compiled
once per set of submodels and reused, so the fit's row is its compiled time; a fresh
`phctl fit-coupling` process compiles it once).
Also reported: the test one-step errors, the error of the fitted C, and the error
of C fitted from 4 transitions of the composite's own trajectories (rolled out in
float64), where the submodels are exact and only the precision of the fit limits it.
Last, `phctl train --steps --cli-steps` end to end in a fresh process, without and with
--x64 (imports, data and compilation included, with the persistent compilation
cache off so that neither run finds the other's programs or an earlier run's; 0 skips it).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from timing import PHCTL, best_of, process_seconds

from phctl.coupling import estimate_coupling, fit_coupling_lstsq, free_entries
from phctl.coupling._fit import _gauss_newton_step
from phctl.data import sample_transitions
from phctl.io.hdf5 import read_trajectories
from phctl.metrics import evaluate, one_step_error, predict_trajectories
from phctl.models import PHNNConfig
from phctl.simulation import to_float64
from phctl.systems import Composite
from phctl.training import TrainOptions, fit, init_model

DATA = Path(__file__).resolve().parent.parent / "sample_data"


def fit_compiled(subs, x, u, xn, dt, iterations=8):
    """What fit_coupling computes (least squares, then Gauss-Newton on the RK4 residual),
    with the Gauss-Newton step compiled once: the cost of the arithmetic alone."""
    subs = tuple(subs)
    dims = tuple(s.state_dim for s in subs)
    ab = np.array(free_entries(dims))
    entries = (tuple(int(i) for i in ab[:, 0]), tuple(int(j) for j in ab[:, 1]), sum(dims))  # as fit_coupling
    dt = jnp.asarray(dt, x.dtype)
    held, w = jnp.zeros(0, x.dtype), jnp.ones(sum(dims), x.dtype)  # no entry held; unit weights

    def fit():
        C = fit_coupling_lstsq(subs, x, u, xn, float(dt))
        c = jnp.asarray(C[ab[:, 0], ab[:, 1]], x.dtype)
        for _ in range(iterations):
            c = c + _gauss_newton_step(subs, c, held, x, u, xn, dt, w, entries=entries)
        return c

    return fit


def run(dtype, steps: int, repeats: int) -> dict:
    cast = lambda *a: [jnp.asarray(np.asarray(v, dtype)) for v in a]  # noqa: E731
    out, subs = {}, []
    for i in (1, 2):
        data, test = read_trajectories(DATA / f"smd{i}_train.h5"), read_trajectories(DATA / f"smd{i}_test.h5")
        config = PHNNConfig(state_dim=data.state_dim, control_dim=data.control_dim)
        model = init_model(config, 0)
        options = TrainOptions(steps=steps)
        transitions = cast(*data.transitions())
        out[f"train{i}"], trained = best_of(
            lambda m=model, t=transitions, d=data.dt, o=options: fit(m, t, d, o).model, repeats, warmup=1
        )
        subs.append(trained)
        ts, tu = cast(test.states, test.controls_or_zeros(config.control_dim))
        out[f"err{i}"] = float(one_step_error(trained, ts, tu, jnp.asarray(test.dt, dtype)))
    C_true = np.load(DATA / "coupling.npy")
    comp_train, comp_test = (
        read_trajectories(DATA / "composite_train.h5"),
        read_trajectories(DATA / "composite_test.h5"),
    )
    x, u, xn = sample_transitions(comp_train.states, comp_train.controls_or_zeros(2), 4, 0)
    out["fit"], C = best_of(lambda: estimate_coupling(subs, *cast(x, u, xn), comp_train.dt), repeats, warmup=1)
    out["fit_err"] = float(np.max(np.abs(C - C_true)))
    out["fit_compiled"], _ = best_of(fit_compiled(subs, *cast(x, u, xn), comp_train.dt), repeats, warmup=1)
    composite = Composite(subs, jnp.asarray(C_true, dtype))
    states, controls = cast(comp_test.states, comp_test.controls_or_zeros(2))
    out["rollout"], (metrics, _) = best_of(
        lambda: evaluate(composite, states, controls, comp_test.dt), repeats, warmup=1
    )
    out["comp_err"], out["comp_rollout_err"] = metrics["one_step_error"], metrics["rollout_error"]
    # Trajectories of the learned composite itself (float64), so the submodels are exact for them.
    with jax.enable_x64(True):
        own = np.asarray(
            predict_trajectories(
                to_float64(composite),
                jnp.asarray(comp_train.states[:, 0]),
                jnp.asarray(comp_train.controls_or_zeros(2)),
                jnp.asarray(comp_train.dt),
            )
        )
    x, u, xn = sample_transitions(own, comp_train.controls_or_zeros(2), 4, 0)
    out["exact_fit_err"] = float(np.max(np.abs(estimate_coupling(subs, *cast(x, u, xn), comp_train.dt) - C_true)))
    return out


def cli_train(steps: int, *flags) -> float:
    """`phctl train` end to end in a fresh process, into a fresh store, the compilation cache off."""
    return process_seconds(
        lambda store: [
            *PHCTL,
            "train",
            "--data",
            DATA / "smd1_train.h5",
            "--steps",
            steps,
            "--store",
            store,
            "-q",
            *flags,
        ]
    )


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--cli-steps", type=int, default=20_000)
    args = ap.parse_args()
    r32 = run(np.float32, args.steps, args.repeats)
    with jax.enable_x64(True):
        r64 = run(np.float64, args.steps, args.repeats)
    print(f"jax {jax.__version__} on {jax.devices()[0].device_kind}; best of {args.repeats} after compilation\n")
    print("| measure | float32 | float64 (`--x64`) | float64 / float32 |")
    print("| --- | ---: | ---: | ---: |")
    rows = [
        (f"train submodel 1, {args.steps:,} steps (s)", "train1", ".3f"),
        (f"train submodel 2, {args.steps:,} steps (s)", "train2", ".3f"),
        ("fit C, 4 transitions, rk4, compiled (s)", "fit", ".3f"),
        ("  same arithmetic with that step compiled once: least squares + 8 steps (s)", "fit_compiled", ".4f"),
        ("roll out the composite, 20 x 500 steps (s)", "rollout", ".3f"),
        ("submodel 1 test one-step error", "err1", ".3e"),
        ("submodel 2 test one-step error", "err2", ".3e"),
        ("composite (known C) test one-step error", "comp_err", ".3e"),
        ("composite (known C) test rollout error", "comp_rollout_err", ".3e"),
        ("fitted C, max entry-wise error (learned submodels)", "fit_err", ".3e"),
        ("same, on the composite's own trajectories (submodels exact)", "exact_fit_err", ".3e"),
    ]
    if args.cli_steps:
        r32["cli"], r64["cli"] = cli_train(args.cli_steps), cli_train(args.cli_steps, "--x64")
        rows.insert(0, (f"`phctl train --steps {args.cli_steps}`, end to end, fresh process (s)", "cli", ".1f"))
    for label, key, fmt in rows:
        ratio = (
            f"{r64[key] / r32[key]:.2f}x"
            if key in ("cli", "train1", "train2", "fit", "fit_compiled", "rollout")
            else ""
        )
        print(f"| {label} | {r32[key]:{fmt}} | {r64[key]:{fmt}} | {ratio} |")


if __name__ == "__main__":
    main()

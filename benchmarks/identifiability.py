"""Does restricting R (and H) make composites right? R on all coordinates against R on the momenta.

    python benchmarks/identifiability.py [--runs 3] [--steps 20000] [--variants all,momenta,...]

Three setups, each part trained from its own data only, with the same data and seeds for
every variant:

  paper    the paper's parts (spring-mass-damper m=1, k=1.2 / 1.5, b=1.7, cubic damping),
           data from phctl's simulator with fresh seeds; also the ten-subsystem chain
  duffing  a Duffing part (k=1, a=2, linear damping b=0.5) joined by the spring of a linear part
           (m=0.8, k=1.5, quadratic damping b=0.8)
  cosh     a cosh-potential part (m=1.2, k=0.8, cubic damping b=1) joined to a linear part (m=1,
           k=2, linear damping b=0.3)

The last two are simulated by scipy (tests/helpers/reference_systems.py), not by phctl. Variants are
the training defaults with one change each: `all` (the paper's full R), `momenta` (R on the p
coordinates: the default), `separable` (momenta and H = V(q) + T(p)), `input-momenta`
(momenta and G on the p coordinates only).

Columns (means over runs; C errors over 5 draws of 4 composite transitions per run):
  gradH %        mean ||grad H_theta - grad H|| / mean ||grad H|| over each part's test states
                 (worst part)
  free           free directions of the first-order identifiability check (phctl.models)
  comp known %   composite one-step error with the true C, % of the identity predictor's
  rollout %      the same composite's rollout error, % of the mean state norm
  C med / worst  largest entry-wise error of C fitted from 4 transitions: median / worst of 5 draws
                 per run, then the median (worst) over runs
  comp fit %     composite one-step error with the fitted C (median draw), % of identity
  chain %        (paper) rollout error of nine submodel-1 and one submodel-2 in a chain, 2000 steps,
                 % of the mean state norm
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from helpers.reference_systems import PAIR_COUPLING, Part, dataset, pair_field  # noqa: E402

from phctl.coupling import estimate_coupling
from phctl.data import sample_transitions  # noqa: E402
from phctl.metrics import identity_one_step_error, one_step_error, predict_trajectories, rollout_error  # noqa: E402
from phctl.models import (
    PHNNConfig,  # noqa: E402
    check_model,  # noqa: E402
)
from phctl.simulation import simulate_system, sine_controls  # noqa: E402
from phctl.systems import Composite, assemble, chain_coupling, parse_subsystem  # noqa: E402
from phctl.training import TrainOptions, fit, init_model  # noqa: E402

DT, N, T, NT = 0.01, 100, 500, 20
VARIANTS = {
    "all": {"dissipation_on": "all"},
    "momenta": {"dissipation_on": "momenta"},
    "separable": {"dissipation_on": "momenta", "hamiltonian": "separable"},
    "input-momenta": {"dissipation_on": "momenta", "input_on": "momenta"},
}


class PhctlPart:
    """A phctl spring-mass-damper as the setups see parts: a field and a true grad H."""

    def __init__(self, spec: str):
        self.system = parse_subsystem(spec)

    def grad_h(self, x):
        with jax.enable_x64(True):
            return np.asarray(jax.vmap(self.system.grad_hamiltonian)(jnp.asarray(x, jnp.float64)))


def phctl_data(system, n_traj, steps, seed, forced):
    rng = np.random.default_rng(seed)
    x0 = rng.uniform(-1.0, 1.0, (n_traj, system.state_dim))
    m = system.control_dim
    u = sine_controls(rng, n_traj, steps, DT, m, forced) if forced else np.zeros((n_traj, steps, m))
    d = simulate_system(system, x0, u, DT)
    return d.states, d.controls


def setups(run: int):
    """name -> (parts, part train sets, part test sets, composite test set, composite pool)."""
    base = 100 * run
    s1, s2 = PhctlPart("spring-mass-damper:m=1,k=1.2,b=1.7"), PhctlPart("spring-mass-damper:m=1,k=1.5,b=1.7")
    true_c = Composite([s1.system, s2.system], chain_coupling(2))
    yield (
        "paper",
        (
            (s1, s2),
            [phctl_data(s1.system, N, T, 7001 + base, []), phctl_data(s2.system, N, T, 7002 + base, [0])],
            [phctl_data(s1.system, NT, T, 7003, []), phctl_data(s2.system, NT, T, 7004, [0])],
            phctl_data(true_c, NT, T, 7005, [1]),
            phctl_data(true_c, N, T, 7006 + base, [1]),
        ),
    )
    for name, parts in (
        (
            "duffing",
            (Part("duffing", "linear", m=1.0, k=1.0, a=2.0, b=0.5), Part("linear", "quadratic", m=0.8, k=1.5, b=0.8)),
        ),
        ("cosh", (Part("cosh", "cubic", m=1.2, k=0.8, b=1.0), Part("linear", "linear", m=1.0, k=2.0, b=0.3))),
    ):

        def field(x, u, parts=parts):
            return pair_field(parts, x, u)

        yield (
            name,
            (
                parts,
                [dataset(p.field, 2, 1, N, T, DT, 8001 + base + i, [0]) for i, p in enumerate(parts)],
                [dataset(p.field, 2, 1, NT, T, DT, 8003 + i, [0]) for i, p in enumerate(parts)],
                dataset(field, 4, 2, NT, T, DT, 8005, [1]),
                dataset(field, 4, 2, N, T, DT, 8006 + base, [1]),
            ),
        )


def f32(*arrays):
    return [jnp.asarray(a, jnp.float32) for a in arrays]


def transitions(states, controls):
    """(x, u, x_next) of every trajectory, flattened, in float32 as training sees them."""
    return [np.asarray(a.reshape(-1, a.shape[-1]), np.float32) for a in (states[:, :-1], controls, states[:, 1:])]


def evaluate_variant(variant: dict, parts, train_sets, test_sets, comp_test, pool, run: int, steps: int, chain):  # noqa: PLR0913 - a benchmark's one experiment, all its inputs
    models, grad_errors, free = [], [], []
    for i, ((s, u), (ts, _)) in enumerate(zip(train_sets, test_sets)):
        config = PHNNConfig(state_dim=2, control_dim=1, **variant)
        model = fit(
            init_model(config, 10 * run + i), transitions(s, u), DT, TrainOptions(steps=steps, seed=10 * run + i)
        ).model
        x = ts[:, :-1].reshape(-1, 2)
        learned = np.asarray(jax.vmap(model.grad_hamiltonian)(jnp.asarray(x, jnp.float32)), np.float64)
        true = parts[i].grad_h(x)
        grad_errors.append(np.mean(np.linalg.norm(learned - true, axis=-1)) / np.mean(np.linalg.norm(true, axis=-1)))
        free.append(check_model(model, s)[0].free_directions)
        models.append(model)
    cs, cu = comp_test
    cs32, cu32 = f32(cs, cu)
    dt32 = jnp.asarray(DT, jnp.float32)
    identity = float(identity_one_step_error(cs32))
    known = assemble(models, PAIR_COUPLING)
    pred = predict_trajectories(known, cs32[:, 0], cu32, dt32)
    row = {
        "gradH": 100 * max(grad_errors),
        "free": max(free),
        "comp_known": 100 * float(one_step_error(known, cs32, cu32, dt32)) / identity,
        "rollout": 100 * float(rollout_error(pred, cs32)) / float(jnp.mean(jnp.linalg.norm(cs32, axis=-1))),
    }
    c_errors, fit_errors = [], []
    for draw in range(5):
        x, u, xn = (np.asarray(a, np.float32) for a in sample_transitions(pool[0], pool[1], 4, seed=1000 * run + draw))
        C = estimate_coupling(models, x, u, xn, DT)
        c_errors.append(float(np.max(np.abs(C - PAIR_COUPLING))))
        fit_errors.append(100 * float(one_step_error(assemble(models, C), cs32, cu32, dt32)) / identity)
    row["C_med"], row["C_worst"] = float(np.median(c_errors)), float(np.max(c_errors))
    row["comp_fit"] = float(np.median(fit_errors))
    if chain is not None:
        chs, chu = f32(*chain)
        chained = assemble([models[0]] * 9 + [models[1]], chain_coupling(10))
        pred = predict_trajectories(chained, chs[:, 0], chu, dt32)
        row["chain"] = 100 * float(rollout_error(pred, chs)) / float(jnp.mean(jnp.linalg.norm(chs, axis=-1)))
    return row


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", type=int, default=3, help="independent runs (training data and seeds) [3]")
    p.add_argument("--steps", type=int, default=20_000, help="training steps per part [20000]")
    p.add_argument("--variants", default=",".join(VARIANTS), help=f"comma-separated, of {', '.join(VARIANTS)}")
    p.add_argument("--setups", default="paper,duffing,cosh")
    a = p.parse_args(argv)
    variants = [v for v in a.variants.split(",") if v]
    wanted = set(a.setups.split(","))
    start = time.perf_counter()
    s1 = parse_subsystem("spring-mass-damper:m=1,k=1.2,b=1.7")
    s2 = parse_subsystem("spring-mass-damper:m=1,k=1.5,b=1.7")
    chain = phctl_data(Composite([s1] * 9 + [s2], chain_coupling(10)), NT, 2000, 7017, [9])
    rows: dict[tuple[str, str], list[dict]] = {}
    for run in range(a.runs):
        for name, (parts, train_sets, test_sets, comp_test, pool) in setups(run):
            if name not in wanted:
                continue
            for v in variants:
                r = evaluate_variant(
                    VARIANTS[v],
                    parts,
                    train_sets,
                    test_sets,
                    comp_test,
                    pool,
                    run,
                    a.steps,
                    chain if name == "paper" else None,
                )
                rows.setdefault((name, v), []).append(r)
                print(
                    f"  run {run} {name:8s} {v:14s} " + " ".join(f"{k} {x:.3g}" for k, x in r.items()),
                    file=sys.stderr,
                    flush=True,
                )
    cols = ["gradH", "free", "comp_known", "rollout", "C_med", "C_worst", "comp_fit", "chain"]
    heads = ["gradH %", "free", "comp known %", "rollout %", "C med", "C worst", "comp fit %", "chain %"]
    print("| setup | variant | " + " | ".join(heads) + " |")
    print("| --- | --- | " + " | ".join("---:" for _ in heads) + " |")
    for (name, v), rs in rows.items():
        cells = []
        for c in cols:
            vals = [r[c] for r in rs if c in r]
            if not vals:
                cells.append("")
            elif c == "C_med":
                cells.append(f"{np.median(vals):.2g}")
            elif c in ("C_worst", "free"):
                cells.append(f"{np.max(vals):.2g}")
            else:
                cells.append(f"{np.mean(vals):.3g}")
        print(f"| {name} | {v} | " + " | ".join(cells) + " |")
    print(
        f"\n{a.runs} run(s) of {a.steps} steps per part; {time.perf_counter() - start:.0f} s; "
        f"jax {jax.__version__} on {jax.default_backend()}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Regenerate the figures of Neary & Topcu (L4DC 2023), section 6, and one the paper has not.

    python examples/reproduce.py OUT_DIR [--seeds 10] [--steps 20000]

writes into OUT_DIR, each figure as a PNG with the numbers behind it (CSV and JSON):

  fig2_losses       test one-step error of both submodels and of their composite (known C,
                    no composite training data) over training: median, 25th-75th percentiles
  fig3_trajectories true and predicted trajectories of both subsystems and of the composite
                    with C fitted from 4 transitions
  fig4_power        dH_c/dt along an unforced predicted composite trajectory, and the truth
  fig5_chain        ten subsystems (nine of subsystem 1, subsystem 2 forced at the end), 2000 steps
  fige_data_efficiency
                    composite test error against the number of composite transitions seen:
                    composition of the submodels with C fitted from them, against monolithic
                    PHNNs trained from scratch on the same transitions
  theorem1.json     Theorem 1's terms, bound and measured vector-field error of each run's
                    composite (known C) on the composite test states (see phctl.bound)
  summary.json      the settings, the key numbers and the time each part took

Setup (paper appendix B): subsystem 1 m=1, k=1.2, b=1.7 unforced; subsystem 2 m=1, k=1.5,
b=1.7 with a sine force; 100 training trajectories of 500 steps at dt=0.01 from x0 in [-1, 1]^n;
20 test trajectories each; the composite's test set forces subsystem 2 only. Every run r (of
--seeds) draws its own training data and initial weights; the test sets are shared. Everything
goes through phctl's library (simulation, training, coupling fit, metrics); nothing is
hard-coded but the setup above.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from phctl.bound import composite_error_bound, sample_states
from phctl.coupling import estimate_coupling
from phctl.data import sample_transitions
from phctl.io.atomic import write_bytes_atomic
from phctl.io.plot import draw_trajectory, pyplot, save_figure
from phctl.metrics import evaluate, identity_one_step_error, one_step_error, predict_trajectories
from phctl.models import PHNNConfig
from phctl.simulation import simulate_system, sine_controls, to_float64
from phctl.systems import Composite, assemble, chain_coupling, parse_subsystem
from phctl.training import Monitor, TrainOptions, fit, init_model

S1 = "spring-mass-damper:m=1,k=1.2,b=1.7"
S2 = "spring-mass-damper:m=1,k=1.5,b=1.7"
DT = 0.01
DPI = 110


def parse_args(argv):
    p = argparse.ArgumentParser(
        description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("out_dir", type=Path)
    p.add_argument("--seeds", type=int, default=10, help="independent runs (data and initial weights) [10]")
    p.add_argument("--steps", type=int, default=20_000, help="training steps per submodel [20000]")
    p.add_argument("--eval-points", type=int, default=40, help="test evaluations during training [40]")
    p.add_argument("--train-trajectories", type=int, default=100)
    p.add_argument("--test-trajectories", type=int, default=20)
    p.add_argument("--trajectory-steps", type=int, default=500)
    p.add_argument("--chain-steps", type=int, default=2000)
    p.add_argument(
        "--fit-transitions", type=int, default=4, help="composite transitions C is fitted from in fig. 3 [4]"
    )
    p.add_argument(
        "--transitions",
        default="4,16,64,256,1024,4096",
        help="composite training set sizes of figure e [4,16,64,256,1024,4096]",
    )
    p.add_argument("--baseline-seeds", type=int, default=5, help="runs of the monolithic baselines (figure e) [5]")
    p.add_argument("--baseline-steps", type=int, default=None, help="training steps of a baseline [--steps]")
    a = p.parse_args(argv)
    a.transitions = [int(s) for s in a.transitions.split(",") if s.strip()]
    a.baseline_seeds = min(a.baseline_seeds, a.seeds)
    a.baseline_steps = a.baseline_steps or a.steps
    if min(a.seeds, a.steps, a.eval_points, a.baseline_seeds, a.baseline_steps) < 1 or not a.transitions:
        p.error(
            "--seeds, --steps, --eval-points, --baseline-seeds, --baseline-steps must be >= 1 "
            "and --transitions non-empty"
        )
    return a


# ---------------------------------------------------------------- data and models


def make_data(system, trajectories: int, steps: int, seed: int, forced: list[int]):
    """As `phctl simulate` draws it: x0 ~ U[-1, 1]^n, then a sine on the ``forced`` input channels."""
    rng = np.random.default_rng(seed)
    x0 = rng.uniform(-1.0, 1.0, (trajectories, system.state_dim))
    m = system.control_dim
    u = sine_controls(rng, trajectories, steps, DT, m, forced) if forced else np.zeros((trajectories, steps, m))
    return simulate_system(system, x0, u, DT)


def f32(traj):
    """(states, controls, dt) of a dataset as float32 device arrays, as the CLI evaluates."""
    return jnp.asarray(traj.states, jnp.float32), jnp.asarray(traj.controls, jnp.float32), jnp.asarray(DT, jnp.float32)


def transitions32(traj):
    return tuple(np.asarray(a, np.float32) for a in traj.transitions())


def train_with_snapshots(config, data, test, seed: int, steps: int, eval_every: int):
    """Train one PHNN; returns (final model, [(step, test error, model snapshot)], seconds)."""
    ts, tu, tdt = f32(test)
    model = init_model(config, seed)
    snaps = [(0, float(one_step_error(model, ts, tu, tdt)), model)]
    pending = []

    def record(m):
        pending.append(m)
        return one_step_error(m, ts, tu, tdt)

    start = time.perf_counter()
    result = fit(
        model,
        transitions32(data),
        DT,
        TrainOptions(steps=steps, seed=seed),
        monitor=Monitor(evaluate=record, eval_every=eval_every),
    )
    seconds = time.perf_counter() - start
    evaluated = [e for e in result.history if "test_error" in e]
    snaps += [(e["step"], e["test_error"], m) for e, m in zip(evaluated, pending)]
    return result.model, snaps, seconds


def quartiles(values, axis=0):
    q25, q50, q75 = np.percentile(np.asarray(values, float), [25, 50, 75], axis=axis)
    return q25, q50, q75


def write_csv(path: Path, header: list[str], rows) -> None:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    for r in rows:
        w.writerow([f"{v:.8g}" if isinstance(v, float) else v for v in r])
    write_bytes_atomic(path, buf.getvalue().encode())


def write_json(path: Path, obj) -> None:
    write_bytes_atomic(path, (json.dumps(obj, indent=1) + "\n").encode())


# ---------------------------------------------------------------- figures


def figure2(out: Path, runs, steps_axis):
    """Test one-step errors over training, median and 25th-75th percentiles over the runs."""
    plt = pyplot()
    curves = {key: np.array([r[key] for r in runs]) for key in ("sub1", "sub2", "composite")}
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    style = {
        "composite": ("C0", "composite, known C (no composite data)"),
        "sub1": ("C1", "submodel 1"),
        "sub2": ("C2", "submodel 2"),
    }
    stats = {}
    for key, (color, label) in style.items():
        q25, q50, q75 = quartiles(curves[key])
        stats[key] = {"q25": q25.tolist(), "median": q50.tolist(), "q75": q75.tolist()}
        ax.plot(steps_axis, q50, color=color, lw=1.8, label=label)
        ax.fill_between(steps_axis, q25, q75, color=color, alpha=0.25, lw=0)
    ax.set_yscale("log")
    ax.set_xlabel("training step")
    ax.set_ylabel("test one-step error (mean Euclidean)")
    ax.set_title(f"Fig. 2: prediction loss during training (median, 25-75%, {len(runs)} runs)", fontsize=10)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    save_figure(fig, out / "fig2_losses.png", dpi=DPI)
    rows = [
        (int(s), r, float(runs[r]["sub1"][i]), float(runs[r]["sub2"][i]), float(runs[r]["composite"][i]))
        for r in range(len(runs))
        for i, s in enumerate(steps_axis)
    ]
    write_csv(
        out / "fig2_losses.csv", ["step", "run", "sub1_test_error", "sub2_test_error", "composite_test_error"], rows
    )
    final = {
        key: {"median": stats[key]["median"][-1], "q25": stats[key]["q25"][-1], "q75": stats[key]["q75"][-1]}
        for key in stats
    }
    write_json(out / "fig2_losses.json", {"steps": [int(s) for s in steps_axis], **stats, "final": final})
    return final


def figure3(out: Path, models, tests, C_fit, C_true, transitions_used):
    """Predicted against true trajectories: subsystems (left), composite with fitted C (right)."""
    plt = pyplot()
    fig, axes = plt.subplots(2, 2, figsize=(10, 5.6), sharex=True)
    summary, columns, header = {}, [], []
    panels = [
        (0, 0, "sub1", slice(0, 2), "submodel 1 (unforced)", ["dq1", "p1"]),
        (1, 0, "sub2", slice(0, 2), "submodel 2 (sine force)", ["dq2", "p2"]),
        (0, 1, "composite", slice(0, 2), "composite, fitted C: subsystem 1", ["dq1", "p1"]),
        (1, 1, "composite", slice(2, 4), "composite, fitted C: subsystem 2", ["dq2", "p2"]),
    ]
    predicted = {}
    for key in ("sub1", "sub2", "composite"):
        states, controls, dt = f32(tests[key])
        metrics, pred = evaluate(models[key], states, controls, dt)
        summary[key] = metrics
        predicted[key] = np.asarray(pred[0], np.float64)
    t = np.arange(tests["sub1"].states.shape[1]) * DT
    header.append("t")
    columns.append(t)
    for row, col, key, sl, title, names in panels:
        ax = axes[row, col]
        true = tests[key].states[0][:, sl]
        draw_trajectory(ax, t, true, predicted[key][:, sl], names, colors=["C1", "C2"] if col == 0 else ["C0", "C3"])
        ax.set_title(title, fontsize=9, loc="left")
        ax.legend(fontsize=7, ncol=3, loc="best")
        ax.grid(alpha=0.3)
        prefix = key if key != "composite" else f"composite_{'s1' if sl.start == 0 else 's2'}"
        for c, name in enumerate(names):
            header += [f"{prefix}_{name}_true", f"{prefix}_{name}_pred"]
            columns += [true[:, c], predicted[key][:, sl][:, c]]
    for ax in axes[-1]:
        ax.set_xlabel("time (s)")
    err = float(np.max(np.abs(C_fit - C_true)))
    fig.suptitle(
        f"Fig. 3: test trajectory 0, true (black) and predicted (dashed); C fitted from "
        f"{transitions_used} transitions (largest entry error {err:.1e})",
        fontsize=10,
    )
    fig.tight_layout()
    save_figure(fig, out / "fig3_trajectories.png", dpi=DPI)
    write_csv(out / "fig3_trajectories.csv", header, zip(*[c.tolist() for c in columns]))
    result = {
        "C_fit": C_fit.tolist(),
        "C_true": C_true.tolist(),
        "C_max_abs_error": err,
        "transitions": transitions_used,
        "metrics_on_test_sets": summary,
        "rollout_error_trajectory_0": {
            k: float(np.mean(np.linalg.norm(predicted[k][1:] - tests[k].states[0][1:], axis=-1))) for k in predicted
        },
    }
    write_json(out / "fig3_trajectories.json", result)
    return result


def figure4(out: Path, learned: Composite, true: Composite, x0: np.ndarray, steps: int):
    """dH_c/dt along an unforced trajectory: the model's along its prediction, the truth along the truth."""
    plt = pyplot()
    zeros = np.zeros((1, steps, learned.control_dim))
    truth = simulate_system(true, x0[None], zeros, DT).states[0]
    with jax.enable_x64(True):
        t64 = to_float64(true)
        true_power = np.asarray(
            jax.vmap(t64.power_violation)(jnp.asarray(truth), jnp.zeros((steps + 1, true.control_dim)))
        )
    pred = predict_trajectories(
        learned, jnp.asarray(x0[None], jnp.float32), jnp.asarray(zeros, jnp.float32), jnp.asarray(DT, jnp.float32)
    )[0]
    # With u = 0 the power violation dH/dt - y^T u is dH/dt itself.
    pred_power = np.asarray(
        jax.vmap(learned.power_violation)(pred, jnp.zeros((steps + 1, learned.control_dim), jnp.float32)), np.float64
    )
    t = np.arange(steps + 1) * DT
    fig, ax = plt.subplots(figsize=(6.4, 3.6))
    ax.plot(t, true_power, color="black", lw=2.2, label="true dH_c/dt (true trajectory)")
    ax.plot(t, pred_power, color="C0", lw=1.4, ls="--", label="composite PHNN dH_c,theta/dt (predicted trajectory)")
    ax.axhline(0.0, color="grey", lw=0.8)
    ax.set_xlabel("time (s)")
    ax.set_ylabel("dH/dt")
    ax.set_title(f"Fig. 4: no input; max of the model's dH/dt = {pred_power.max():.2g} (<= 0)", fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="lower right")
    save_figure(fig, out / "fig4_power.png", dpi=DPI)
    write_csv(
        out / "fig4_power.csv",
        ["t", "true_dHdt", "predicted_dHdt"],
        zip(t.tolist(), true_power.tolist(), pred_power.tolist()),
    )
    result = {
        "x0": x0.tolist(),
        "steps": steps,
        "max_predicted_dHdt": float(pred_power.max()),
        "max_true_dHdt": float(true_power.max()),
        "max_abs_difference": float(np.max(np.abs(pred_power - true_power))),
        "integral_true": float(np.sum(true_power[:-1]) * DT),
        "integral_predicted": float(np.sum(pred_power[:-1]) * DT),
    }
    write_json(out / "fig4_power.json", result)
    return result


def figure5(out: Path, learned: Composite, test):
    """The chain: elongation and momentum of every subsystem, offset for legibility."""
    plt = pyplot()
    states, controls, dt = f32(test)
    metrics, pred = evaluate(learned, states, controls, dt)
    pred0, true0 = np.asarray(pred[0], np.float64), test.states[0]
    k = true0.shape[1] // 2
    t = np.arange(true0.shape[0]) * DT
    fig, axes = plt.subplots(1, 2, figsize=(11, 6.0), sharex=True)
    spread = 2.0 * max(np.max(np.abs(true0[:, 0::2])), np.max(np.abs(true0[:, 1::2])))
    for ax, comp, name in ((axes[0], 0, "elongation dq_i"), (axes[1], 1, "momentum p_i")):
        for i in range(k):
            off = spread * (k - 1 - i)
            ax.plot(t, true0[:, 2 * i + comp] + off, color="black", lw=1.4, alpha=0.8, label="true" if i == 0 else None)
            ax.plot(t, pred0[:, 2 * i + comp] + off, color=f"C{i}", lw=1.1, ls="--")
        ax.set_yticks([spread * (k - 1 - i) for i in range(k)], [f"{i + 1}" for i in range(k)])
        ax.set_ylabel("subsystem (offset)")
        ax.set_xlabel("time (s)")
        ax.set_title(name, fontsize=9, loc="left")
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8, loc="upper right")
    ratio = metrics["one_step_error"] / metrics["identity_one_step_error"]
    fig.suptitle(
        f"Fig. 5: ten subsystems, sine force on subsystem 10, test trajectory 0 (true black, predicted "
        f"coloured); one-step error {ratio:.2%} of identity's, rollout error "
        f"{metrics['rollout_error'] / metrics['mean_state_norm']:.1%} of mean state norm",
        fontsize=9,
    )
    fig.tight_layout()
    save_figure(fig, out / "fig5_chain.png", dpi=DPI)
    every = 10
    header = ["t"] + [f"{w}{i + 1}_{s}" for i in range(k) for w in ("dq", "p") for s in ("true", "pred")]
    rows = []
    for n in range(0, true0.shape[0], every):
        row = [float(t[n])]
        for c in range(2 * k):
            row += [float(true0[n, c]), float(pred0[n, c])]
        rows.append(row)
    write_csv(out / "fig5_chain.csv", header, rows)
    result = {
        "metrics_on_test_set": metrics,
        "test_trajectories": int(test.states.shape[0]),
        "steps": int(test.states.shape[1] - 1),
        "csv_every_nth_step": every,
    }
    write_json(out / "fig5_chain.json", result)
    return result


def figure_e(out: Path, table, transitions, known_c, identity):
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    style = {
        "composition": ("C0", "o", "composition, C fitted from the transitions"),
        "monolithic": ("C3", "s", "monolithic PHNN (canonical J), from scratch"),
        "monolithic_true_J": ("C4", "^", "monolithic PHNN given the true J_c, from scratch"),
    }
    stats = {}
    for key, (color, marker, label) in style.items():
        vals = np.array(table[key])  # [runs, len(transitions)]
        q25, q50, q75 = quartiles(vals)
        stats[key] = {"runs": int(vals.shape[0]), "q25": q25.tolist(), "median": q50.tolist(), "q75": q75.tolist()}
        ax.plot(transitions, q50, color=color, marker=marker, lw=1.6, label=f"{label} ({vals.shape[0]} runs)")
        ax.fill_between(transitions, q25, q75, color=color, alpha=0.2, lw=0)
    q25, q50, q75 = quartiles(known_c)
    ax.axhline(q50, color="C0", ls=":", lw=1.2, label="composition, known C (no composite data)")
    ax.axhline(identity, color="grey", ls="--", lw=1.0, label="predictor x[t+1] = x[t]")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("composite training transitions")
    ax.set_ylabel("composite test one-step error")
    ax.set_title("Data efficiency: composing submodels vs learning the composite", fontsize=10)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2)
    save_figure(fig, out / "fige_data_efficiency.png", dpi=DPI)
    rows = []
    for key in style:
        for r, vals in enumerate(table[key]):
            rows += [(key, r, n, float(v)) for n, v in zip(transitions, vals)]
    write_csv(out / "fige_data_efficiency.csv", ["method", "run", "transitions", "composite_test_error"], rows)
    result = {"transitions": transitions, **stats, "known_c_median": float(q50), "identity_one_step_error": identity}
    write_json(out / "fige_data_efficiency.json", result)
    return result


# ---------------------------------------------------------------- the experiment


def main(argv=None) -> int:
    a = parse_args(sys.argv[1:] if argv is None else argv)
    out = a.out_dir
    out.mkdir(parents=True, exist_ok=True)
    clock, timings = time.perf_counter(), {}

    def lap(name):
        nonlocal clock
        now = time.perf_counter()
        timings[name] = round(now - clock, 1)
        clock = now
        print(f"[{name}] {timings[name]:.1f} s", file=sys.stderr, flush=True)

    s1, s2 = parse_subsystem(S1), parse_subsystem(S2)
    C2 = chain_coupling(2)
    true_c = Composite([s1, s2], C2)
    T, N, Nt = a.trajectory_steps, a.train_trajectories, a.test_trajectories
    tests = {
        "sub1": make_data(s1, Nt, T, 12, []),
        "sub2": make_data(s2, Nt, T, 14, [0]),
        "composite": make_data(true_c, Nt, T, 15, [1]),
    }
    pool = make_data(true_c, N, T, 16, [1])  # composite transitions C is fitted from (and baselines train on)
    lap("test data")

    # Fig. 2: train both submodels per run, snapshot them, compose the snapshots with the known C.
    eval_every = max(1, a.steps // a.eval_points)
    config = PHNNConfig(state_dim=2, control_dim=1)
    cs, cu, cdt = f32(tests["composite"])
    runs, finals, train_seconds = [], [], []
    steps_axis = None
    for r in range(a.seeds):
        d1 = make_data(s1, N, T, 1000 + r, [])
        d2 = make_data(s2, N, T, 2000 + r, [0])
        m1, snaps1, t1 = train_with_snapshots(config, d1, tests["sub1"], r, a.steps, eval_every)
        m2, snaps2, t2 = train_with_snapshots(config, d2, tests["sub2"], r, a.steps, eval_every)
        train_seconds += [t1, t2]
        assert [s for s, _, _ in snaps1] == [s for s, _, _ in snaps2]
        steps_axis = [s for s, _, _ in snaps1]
        comp = [
            float(one_step_error(assemble([p, q], C2), cs, cu, cdt)) for (_, _, p), (_, _, q) in zip(snaps1, snaps2)
        ]
        runs.append({"sub1": [e for _, e, _ in snaps1], "sub2": [e for _, e, _ in snaps2], "composite": comp})
        finals.append((m1, m2))
        print(
            f"  run {r}: test errors sub1 {snaps1[-1][1]:.3g}, sub2 {snaps2[-1][1]:.3g}, composite {comp[-1]:.3g}"
            f" ({t1:.1f} s + {t2:.1f} s)",
            file=sys.stderr,
            flush=True,
        )
    fig2 = figure2(out, runs, steps_axis)
    lap("fig2 (training)")

    # Theorem 1 on each run's composite (known C) over the composite test states.
    x, u = sample_states(tests["composite"].states, tests["composite"].controls)
    theorem1 = [composite_error_bound(true_c, assemble(list(m), C2), x, u) for m in finals]
    write_json(
        out / "theorem1.json", {"composite": "known C", "states": "composite test set, t = 0..T-1", "runs": theorem1}
    )
    lap("theorem 1")

    # Fig. 3 and 4: the run-0 submodels, C fitted from a few composite transitions.
    m1, m2 = finals[0]
    x, u, xn = sample_transitions(pool.states, pool.controls, a.fit_transitions, seed=0)
    C_fit = estimate_coupling([m1, m2], *(np.asarray(v, np.float32) for v in (x, u, xn)), DT, method="rk4")
    fitted = assemble([m1, m2], C_fit)
    fig3 = figure3(out, {"sub1": m1, "sub2": m2, "composite": fitted}, tests, C_fit, C2, a.fit_transitions)
    fig4 = figure4(out, fitted, true_c, tests["composite"].states[0, 0], T)
    lap("fig3, fig4")

    # Fig. 5: ten subsystems in a chain, the same two submodels, no new training.
    C10 = chain_coupling(10)
    chain_true = Composite([s1] * 9 + [s2], C10)
    chain_test = make_data(chain_true, Nt, a.chain_steps, 17, [9])
    fig5 = figure5(out, assemble([m1] * 9 + [m2], C10), chain_test)
    lap("fig5")

    # Figure e: composite error against composite data, composition vs monolithic PHNNs.
    known_c = [runs[r]["composite"][-1] for r in range(a.seeds)]
    table = {"composition": [], "monolithic": [], "monolithic_true_J": []}
    Jc = np.asarray(true_c.structure(jnp.zeros(4)))  # blockdiag(J_1, J_2) + C: the composite's true J
    mono_seconds = []
    for r in range(a.seeds):
        row = {key: [] for key in table}
        for n in a.transitions:
            x, u, xn = (np.asarray(v, np.float32) for v in sample_transitions(pool.states, pool.controls, n, seed=r))
            C = estimate_coupling(list(finals[r]), x, u, xn, DT, method="rk4")
            row["composition"].append(float(one_step_error(assemble(list(finals[r]), C), cs, cu, cdt)))
            if r < a.baseline_seeds:
                # Baselines that know nothing of the parts: R on every coordinate.
                for key, cfg, J in (
                    ("monolithic", PHNNConfig(state_dim=4, control_dim=2, dissipation_on="all"), None),
                    ("monolithic_true_J", PHNNConfig(state_dim=4, control_dim=2, structure="custom"), Jc),
                ):
                    start = time.perf_counter()
                    res = fit(init_model(cfg, r, J=J), (x, u, xn), DT, TrainOptions(steps=a.baseline_steps, seed=r))
                    mono_seconds.append(time.perf_counter() - start)
                    row[key].append(float(one_step_error(res.model, cs, cu, cdt)))
        for key in table:
            if row[key]:
                table[key].append(row[key])
        if r < a.baseline_seeds:
            print(
                f"  run {r}: " + "; ".join(f"{k} " + ", ".join(f"{v:.2g}" for v in row[k]) for k in table),
                file=sys.stderr,
                flush=True,
            )
    fige = figure_e(out, table, a.transitions, known_c, float(identity_one_step_error(tests["composite"].states)))
    lap("fige (baselines)")

    summary = {
        "command": "python examples/reproduce.py " + " ".join(sys.argv[1:] if argv is None else argv),
        "settings": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(a).items()},
        "setup": {
            "subsystem_1": S1,
            "subsystem_2": S2,
            "dt": DT,
            "eval_every": eval_every,
            "training": TrainOptions(steps=a.steps).to_json() | {"seed": "run index"},
        },
        "identity_one_step_error": {k: float(identity_one_step_error(v.states)) for k, v in tests.items()},
        "fig2_final_test_error": fig2,
        "theorem1_known_C": {k: [r[k] for r in theorem1] for k in ("measured_error", "bound", "bound_paper_form")},
        "fig3": {
            "C_max_abs_error": fig3["C_max_abs_error"],
            "one_step_error": {k: v["one_step_error"] for k, v in fig3["metrics_on_test_sets"].items()},
        },
        "fig4": {k: fig4[k] for k in ("max_predicted_dHdt", "max_true_dHdt", "max_abs_difference")},
        "fig5": fig5["metrics_on_test_set"],
        "fige_median": {k: dict(zip(map(str, a.transitions), fige[k]["median"])) for k in table},
        "seconds": timings
        | {
            "mean_submodel_training": round(float(np.mean(train_seconds)), 2),
            "mean_baseline_training": round(float(np.mean(mono_seconds)), 2) if mono_seconds else None,
        },
        "software": {"jax": jax.__version__, "backend": jax.default_backend()},
    }
    write_json(out / "summary.json", summary)
    print(
        f"wrote {out}/: fig2_losses, fig3_trajectories, fig4_power, fig5_chain, fige_data_efficiency "
        f"(.png, .csv, .json) and summary.json in {sum(timings.values()):.0f} s",
        file=sys.stderr,
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Hidden coordinates (``phctl train --hidden``) on input-output recordings simulated by SciPy.

Two plants, each one estimation and one validation record driven by different random-phase
multisines, only one coordinate measured (tests/helpers/hidden_plants.py):

  tanks    cascaded tanks in volts with the grey-box structure of the nonlinearbenchmark.org
           plant (Torricelli outflows, the upper tank overflowing above 10 V into the lower
           one), 1,024 samples at Ts = 4 s, the lower level measured with noise 0.02 V;
  duffing  a Silverbox-like Duffing oscillator, the position measured with noise 0.01.

The real cascaded-tanks records cannot be downloaded here (no internet but package
registries): these are stand-ins, and the published table's figures are not claimed.

Per plant, in one run: phctl (train --hidden 1, then rollout of the validation record: its
hidden start estimated from the first --hidden-samples samples), the true model with the same
noise (the true ODE from the true start: its simulation RMS against the noisy record is the
noise's), and the best linear approximation: a second-order linear state-space model (an
output-error model, started at ARX least squares and refined by scipy.optimize.least_squares
on the simulation error of the estimation record). Simulation RMS is over every sample of the
validation record.

    PYTHONPATH=. python benchmarks/hidden.py [--steps 3000] [--lr 3e-3] [--structure canonical|general]
        [--plants tanks,duffing] [--horizon K|FIRST:LAST] [--keep best|last] [--refine N] [--width W]
        [--depth D] [--input constant|mlp|none] [--dissipation mlp|constant|none] [--activation A] [--seed S]
        [--seeds N] [--restarts N] [--batch-size B] [--overflow I]

With ``--seeds N`` the N members train as one ensemble (``train --hidden 1 --seeds``) and the
ensemble's mean, each member's simulation RMS and the 90% band's coverage (calibrated on the
validation share) are printed too; the table's row is then member 0's, the first seed's model.
For the tanks it also prints the error split by whether the true upper tank is at its top, the
upper level read from the hidden coordinate (at the top: held there, or not) and the lower
level's mean error there (negative: the spill missing), the
kept model's step, phctl's training history and the hidden coordinate's range.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from helpers.hidden_plants import (  # noqa: E402
    TANK_TOP,
    Recording,
    duffing,
    duffing_field,
    simulate,
    tanks,
    tanks_field,
)

from phctl import workflows  # noqa: E402
from phctl.io.models import load_model  # noqa: E402
from phctl.io.store import open_store  # noqa: E402
from phctl.models import ModelForm  # noqa: E402
from phctl.training import TrainOptions, simulate_hidden  # noqa: E402


def _oe_simulate(theta, y0, u):
    """y[t] = a1 y[t-1] + a2 y[t-2] + b1 u[t-1] + b2 u[t-2] + c from the first two samples y0."""
    a1, a2, b1, b2, c = theta
    y = np.empty(len(u) + 1)
    y[:2] = y0
    for t in range(2, len(y)):
        y[t] = a1 * y[t - 1] + a2 * y[t - 2] + b1 * u[t - 1] + b2 * u[t - 2] + c
        if not abs(y[t]) < 1e6:  # an unstable trial step of the fit: a large residual, not overflow
            y[t:] = 1e6
            break
    return y


def best_linear(est: Recording, val: Recording) -> float:
    """Validation simulation RMS of the second-order output-error model fitted on ``est``."""
    import scipy.optimize

    y, u = est.measured[:, 0], est.controls[:, 0]
    A = np.column_stack([y[1:-1], y[:-2], u[1:], u[:-1], np.ones(len(y) - 2)])
    theta, *_ = np.linalg.lstsq(A, y[2:], rcond=None)
    fitted = scipy.optimize.least_squares(lambda th: _oe_simulate(th, y[:2], u) - y, theta, method="lm").x
    yv = val.measured[:, 0]
    return float(np.sqrt(np.mean((_oe_simulate(fitted, yv[:2], val.controls[:, 0]) - yv) ** 2)))


def true_model(val: Recording, field, index: int) -> float:
    """Validation simulation RMS of the true ODE from the true start (the noise's own RMS)."""
    states = simulate(field, val.states[0], val.controls, val.dt, method="RK45", tol=1e-8)
    return float(np.sqrt(np.mean((states[:, index] - val.measured[:, 0]) ** 2)))


def _horizon(text: str) -> tuple[int, int]:
    first, _, last = str(text).partition(":")
    return int(first), int(last or first)


def phctl_model(est: Recording, val: Recording, args, directory: Path, width: int) -> dict:
    store = directory / "store"
    chosen = {
        "structure": args.structure,
        "input": args.input,
        "dissipation": args.dissipation,
        "depth": args.depth,
        "activation": args.activation,
        "overflow": args.overflow,
    }
    form = ModelForm(hidden=1, width=args.width or width, **{k: v for k, v in chosen.items() if v is not None})
    options = TrainOptions(
        steps=args.steps,
        horizon=_horizon(args.horizon),
        keep=args.keep,
        learning_rate=args.lr,
        seed=args.seed,
        batch_size=args.batch_size,
        refine=args.refine,
        schedule=args.schedule,
    )
    seeds = None if not args.seeds else tuple(range(args.seed, args.seed + args.seeds))
    begun = time.perf_counter()
    trained = workflows.train(
        est.write(directory / "est.h5"),
        form=form,
        options=options,
        execution=workflows.Execution(seeds=seeds, restarts=args.restarts),
        store=store,
        val_fraction=0.2,
    )
    seconds = time.perf_counter() - begun
    digest = trained.models[0].hash
    result = workflows.rollout(digest, val.write(directory / "val.h5"), store=store)
    if seeds is not None:  # the ensemble's mean, each member's, and the band, as phctl rollout reports them
        assert trained.ensemble_hash is not None
        whole = workflows.rollout(trained.ensemble_hash, directory / "val.h5", store=store).metrics
        members = [m["simulation_rms"][0] for m in whole["members"]]
        print(
            f"ensemble of {len(seeds)} (seeds {seeds[0]}-{seeds[-1]}): mean's simulation RMS "
            f"{whole['simulation_rms'][0]:.4f}, members' {', '.join(f'{v:.4f}' for v in members)} "
            f"(median {np.median(members):.4f}), 90% band coverage {whole['coverage_90']:.3f} "
            f"(calibrated: {whole['calibrated']}), train {seconds:.0f} s"
        )
    # the same rollout with the encoder's start alone (no Gauss-Newton steps on the first samples)
    model = load_model(open_store(store), digest)
    steps = np.full((1, len(val.controls)), val.dt, np.float32)
    alone = np.asarray(
        simulate_hidden(model, val.measured[None].astype(np.float32), val.controls[None].astype(np.float32), steps, 0)
    )
    prediction = np.asarray(
        simulate_hidden(model, val.measured[None].astype(np.float32), val.controls[None].astype(np.float32), steps)
    )[0]
    history = trained.models[0].provenance.get("history") or []
    print("history:", [(h.get("step"), h.get("train_loss"), h.get("val_error")) for h in history])
    restarts = trained.models[0].provenance.get("restarts")
    if restarts is not None:
        print(
            f"restarts: validation errors {dict(zip(restarts['seeds'], restarts['validation_errors']))}, kept seed {restarts['chosen']}"
        )
    if model.overflow_values() is not None:
        print(
            "overflow (learned):",
            model.overflow_values(),
            "started:",
            trained.models[0].provenance.get("linear_start", {}).get("overflow"),
        )
    print(f"hidden coordinate on the validation record: {prediction[:, 1].min():.4g} to {prediction[:, 1].max():.4g}")
    return {
        "prediction": prediction[:, 0],
        "hidden": prediction[:, 1],
        "rms": result.metrics["simulation_rms"][0],
        "encoder_only": float(np.sqrt(np.mean((alone[0, :, 0] - val.measured[:, 0]) ** 2))),
        "train_s": seconds,
        "samples": result.metrics["hidden_start_samples"],
        "kept": trained.models[0].provenance.get("linear_start", {}).get("kept"),
        "refinement": trained.models[0].provenance.get("refinement"),
        "validation": trained.models[0].provenance.get("validation"),
    }


def _upper_level(ours: dict, val: Recording, full: np.ndarray) -> None:
    """Where the tanks' error at the top comes from: the upper level read from the model's hidden
    coordinate and predicted lower level (a quadratic least-squares map fitted on the samples
    below the top; the hidden coordinate is the upper level only up to such a map), and the sign
    of the lower level's error there (negative: the spill into the lower tank is missing)."""
    z, y = ours["hidden"], ours["prediction"]
    features = np.column_stack([np.ones_like(z), z, y, z**2, z * y, y**2])
    coef, *_ = np.linalg.lstsq(features[~full], val.states[~full, 0], rcond=None)
    upper = features @ coef
    print(
        f"tanks: upper level read from the hidden coordinate: RMS {np.sqrt(np.mean((upper - val.states[:, 0])[~full] ** 2)):.3f} V "
        f"below the top, {upper[full].min():.2f} to {upper[full].max():.2f} V at it (true {TANK_TOP:g}); the lower "
        f"level's mean error at the top {np.mean(ours['prediction'][full] - val.states[full, 1]):+.3f} V"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--horizon", default="64", help="K, or FIRST:LAST (a curriculum)")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--seeds",
        type=int,
        default=0,
        help="N > 0: also an ensemble of seeds SEED..SEED+N-1 (train --seeds); the rows are member 0's",
    )
    parser.add_argument("--restarts", type=int, default=1, help="phctl's --restarts: N seeds, the best by validation")
    parser.add_argument("--refine", type=int, default=0, help="phctl's --refine: L-BFGS iterations after Adam")
    parser.add_argument("--schedule", default="cosine")
    parser.add_argument("--keep", default="best", help="phctl's --keep: best (by validation) or last")
    parser.add_argument("--batch-size", type=int, default=32)
    parser.add_argument("--width", type=int, default=None, help="default: 16")
    parser.add_argument("--depth", type=int, default=None)
    parser.add_argument("--input", default=None, help="phctl's --input (default: constant)")
    parser.add_argument("--dissipation", default=None, help="phctl's --dissipation (default: mlp)")
    parser.add_argument("--activation", default=None, help="phctl's --activation (default: tanh)")
    parser.add_argument("--overflow", default=None, help="phctl's --overflow (the tanks: 1, the hidden upper tank)")
    parser.add_argument("--lr", type=float, default=3e-3)
    parser.add_argument("--structure", default=None, help="phctl's --structure (default: canonical)")
    parser.add_argument("--plants", default="tanks,duffing")
    args = parser.parse_args()
    plants = {
        "tanks": (lambda: (tanks(T=1024, seed=0), tanks(T=1024, seed=1)), tanks_field, 1, 16, "V"),
        "duffing": (lambda: (duffing(T=1024, seed=0), duffing(T=1024, seed=1)), duffing_field, 0, 16, ""),
    }
    rows = []
    for name in args.plants.split(","):
        make, field, index, width, unit = plants[name]
        est, val = make()
        with tempfile.TemporaryDirectory() as d:
            ours = phctl_model(est, val, args, Path(d), width)
        rows.append((name, unit, ours, true_model(val, field, index), best_linear(est, val), len(val.measured)))
        if name == "tanks":  # the error split by whether the true upper tank is at its top (overflowing)
            full = val.states[:, 0] >= TANK_TOP - 1e-6
            error = ours["prediction"] - val.measured[:, 0]
            print(
                f"tanks: {full.mean():.1%} of the validation samples at the top; simulation RMS there "
                f"{np.sqrt(np.mean(error[full] ** 2)):.4f} V, elsewhere {np.sqrt(np.mean(error[~full] ** 2)):.4f} V"
            )
            _upper_level(ours, val, full)
            # The validation record's lower level leaves the estimation record's range (above it
            # while the upper tank spills longest): there the networks extrapolate.
            low, high = est.states[:, 1].min(), est.states[:, 1].max()
            outside = (val.states[:, 1] < low) | (val.states[:, 1] > high)
            print(
                f"tanks: {outside.sum()} validation samples with the lower level outside the estimation record's "
                f"{low:.2f} to {high:.2f} V; simulation RMS there {np.sqrt(np.mean(error[outside] ** 2)):.4f} V, "
                f"inside {np.sqrt(np.mean(error[~outside] ** 2)):.4f} V"
            )
    default_input = "mlp" if args.structure == "general" else "constant"  # phctl's default with --hidden
    print(
        f"steps {args.steps}, lr {args.lr}, horizon {args.horizon}, structure {args.structure or 'canonical'}, "
        f"width {args.width or 16}, depth {args.depth or 2}, input {args.input or default_input}, "
        f"dissipation {args.dissipation or 'mlp'}, activation {args.activation or 'tanh'}, batch {args.batch_size}, "
        f"seed {args.seed}, restarts {args.restarts}, refine {args.refine}, schedule {args.schedule}, keep {args.keep}"
    )
    print("| plant | samples | phctl --hidden 1: validation simulation RMS | (encoder's start alone) | "
          "true model, same noise | ratio | best linear (OE 2) | train time | start estimated from | kept |")  # fmt: skip
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- |")
    for name, unit, ours, truth, linear, samples in rows:
        chosen = ours["validation"] or {}
        print(f"{name}: kept the model of step {chosen.get('best_step')} (validation {chosen.get('best_error')})")
        if ours["refinement"]:
            print(f"{name}: refinement {ours['refinement']}")
        print(
            f"| {name} | {samples} | {ours['rms']:.4f} {unit} | {ours['encoder_only']:.4f} {unit} | "
            f"{truth:.4f} {unit} | {ours['rms'] / truth:.2f}x | {linear:.4f} {unit} | {ours['train_s']:.0f} s | "
            f"{ours['samples']} samples | {ours['kept']} |"
        )


if __name__ == "__main__":
    main()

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
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from helpers.hidden_plants import Recording, duffing, duffing_field, simulate, tanks, tanks_field  # noqa: E402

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


def phctl_model(est: Recording, val: Recording, args, directory: Path, width: int) -> dict:
    store = directory / "store"
    form = ModelForm(hidden=1, width=width, **({"structure": args.structure} if args.structure else {}))
    options = TrainOptions(steps=args.steps, horizon=(args.horizon, args.horizon), keep="best", learning_rate=args.lr)
    begun = time.perf_counter()
    trained = workflows.train(
        est.write(directory / "est.h5"), form=form, options=options, store=store, val_fraction=0.2
    )
    seconds = time.perf_counter() - begun
    digest = trained.models[0].hash
    result = workflows.rollout(digest, val.write(directory / "val.h5"), store=store)
    # the same rollout with the encoder's start alone (no Gauss-Newton steps on the first samples)
    model = load_model(open_store(store), digest)
    steps = np.full((1, len(val.controls)), val.dt, np.float32)
    alone = np.asarray(
        simulate_hidden(model, val.measured[None].astype(np.float32), val.controls[None].astype(np.float32), steps, 0)
    )
    return {
        "rms": result.metrics["simulation_rms"][0],
        "encoder_only": float(np.sqrt(np.mean((alone[0, :, 0] - val.measured[:, 0]) ** 2))),
        "train_s": seconds,
        "samples": result.metrics["hidden_start_samples"],
        "kept": trained.models[0].provenance.get("linear_start", {}).get("kept"),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--horizon", type=int, default=64)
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
    print(f"steps {args.steps}, lr {args.lr}, horizon {args.horizon}, structure {args.structure or 'canonical'}")
    print("| plant | samples | phctl --hidden 1: validation simulation RMS | (encoder's start alone) | "
          "true model, same noise | ratio | best linear (OE 2) | train time | start estimated from | kept |")  # fmt: skip
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- |")
    for name, unit, ours, truth, linear, samples in rows:
        print(
            f"| {name} | {samples} | {ours['rms']:.4f} {unit} | {ours['encoder_only']:.4f} {unit} | "
            f"{truth:.4f} {unit} | {ours['rms'] / truth:.2f}x | {linear:.4f} {unit} | {ours['train_s']:.0f} s | "
            f"{ours['samples']} samples | {ours['kept']} |"
        )


if __name__ == "__main__":
    main()

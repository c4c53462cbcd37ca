"""Recordings in a sensor's units: does phctl learn from data in pixels?

Each system is simulated by scipy (not phctl) as one long recording, in the form a camera gives:
positions rounded to 1% of the amplitude, velocities from central differences of the rounded
positions, both in units x100 (pixels). The first 4/5 of the recording is the training data, the
last 1/5 the test. phctl trains with its defaults (``--units auto``, which standardises values in the hundreds), with
``--units raw`` (the raw values, as before units existed), holding out the last fifth of the
training recording for validation (``--val-fraction 0.2``), and that with up to 1,000 L-BFGS
iterations after Adam kept by 64-step validation (``--refine 1000``); the figures are the test one-step
error as a share of the identity predictor's and the RMS of the position error of a rollout from
the first test state over the whole test fifth, in pixels. The baseline is a linear
port-Hamiltonian model fitted by Levenberg-Marquardt (scipy, best of 5 starts) on the RK4
one-step residual, with the canonical J, and for (b) also with learned masses
(J = [[0, M^-1], [-M^-1, 0]]), which velocities need.

    python benchmarks/measured.py [--steps 20000] [--systems a,c] [--units 100] [--variants default,velocities]
        [--velocities-on b]

The defaults include the quadratic part of H (docs/quadratic.md) started at the best linear
port-Hamiltonian model (Levenberg-Marquardt on 16-step windows); ``no-quadratic`` trains without
it, as phctl's defaults did before; the ``quadratic-*`` variants
pair it with the one-step loss, with keep-best on a validation share, and with 16-step windows.

The systems (issue 19): (a) a mass-spring-damper, 870 samples at 30 Hz; (b) two unequal masses
(ratio 1.5) joined by a spring, each with springs to the walls, 500 samples; (c) a Duffing
oscillator, 870 samples. The state is (positions, velocities): for one body of mass 1, p = v.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

import h5py
import numpy as np
from scipy.integrate import solve_ivp

HZ = 30.0


def msd(t, x):  # m = 1, k = 4, b = 0.1
    q, v = x
    return [v, -4.0 * q - 0.1 * v]


def duffing(t, x):  # q'' = -q - q^3 - 0.05 q'
    q, v = x
    return [v, -q - q**3 - 0.05 * v]


def two_masses(t, x):  # m1 = 1, m2 = 1.5, walls k = 3 and 2, coupling k_c = 1.5, light damping
    q1, q2, v1, v2 = x
    f1 = -3.0 * q1 - 1.5 * (q1 - q2) - 0.05 * v1
    f2 = -2.0 * q2 - 1.5 * (q2 - q1) - 0.05 * v2
    return [v1, v2, f1 / 1.0, f2 / 1.5]


SYSTEMS = {
    "a": ("mass-spring-damper", msd, [1.0, 0.0], 870),
    "b": ("two unequal masses", two_masses, [1.0, -0.5, 0.0, 0.0], 500),
    "c": ("Duffing oscillator", duffing, [1.5, 0.0], 870),
}


def recording(rhs, x0, samples: int, units: float) -> np.ndarray:
    """One recording [samples, n]: rounded positions and central-difference velocities, in ``units``."""
    t = np.arange(samples + 2) / HZ
    sol = solve_ivp(rhs, (0, t[-1]), x0, t_eval=t, rtol=1e-10, atol=1e-12).y.T
    d = len(x0) // 2
    q = sol[:, :d]
    step = 0.01 * np.max(np.abs(q), axis=0)  # positions in whole pixels: 1% of the amplitude
    q = np.round(q / step) * step
    v = (q[2:] - q[:-2]) * HZ / 2
    return np.concatenate([q[1:-1], v], axis=1) * units


def _rk4(f, x, dt):
    k1 = f(x)
    k2 = f(x + dt / 2 * k1)
    k3 = f(x + dt / 2 * k2)
    k4 = f(x + dt * k3)
    return x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)


def linear_ph(theta: np.ndarray, n: int, masses: bool) -> np.ndarray:
    """The matrix A of dx/dt = (J - R) Q x: Q = L L^T, R diagonal on the velocities (r^2), and J
    canonical, or [[0, M^-1], [-M^-1, 0]] with a learned diagonal mass M = exp(m)."""
    d = n // 2
    k = n * (n + 1) // 2
    L = np.zeros((n, n))
    L[np.tril_indices(n)] = theta[:k]
    R = np.diag(np.concatenate([np.zeros(d), theta[k : k + d] ** 2]))
    inverse_mass = np.exp(-theta[k + d : k + 2 * d]) if masses else np.ones(d)
    J = np.zeros((n, n))
    J[:d, d:], J[d:, :d] = np.diag(inverse_mass), -np.diag(inverse_mass)
    return (J - R) @ (L @ L.T)


def linear_ph_fit(states: np.ndarray, dt: float, masses: bool, starts: int = 5):
    """Levenberg-Marquardt (scipy) on the RK4 one-step residual of a linear port-Hamiltonian
    model, in standardised units, the best of ``starts`` random starts; returns a predictor."""
    from scipy.optimize import least_squares

    n = states.shape[1]
    scale = states.std(0)
    z = states / scale
    x, xn = z[:-1], z[1:]

    def residual(theta):
        A = linear_ph(theta, n, masses)
        return (_rk4(lambda y: y @ A.T, x, dt) - xn).ravel()

    size = n * (n + 1) // 2 + n // 2 + (n // 2 if masses else 0)
    rng = np.random.default_rng(0)
    best = min(
        (least_squares(residual, rng.normal(size=size), method="lm") for _ in range(starts)), key=lambda r: r.cost
    )
    A = linear_ph(best.x, n, masses)

    def roll(x0: np.ndarray, steps: int) -> np.ndarray:
        out = [x0 / scale]
        for _ in range(steps):
            out.append(_rk4(lambda y: A @ y, out[-1], dt))
        return np.asarray(out) * scale

    def one_step(x: np.ndarray) -> np.ndarray:
        return _rk4(lambda y: y @ A.T, x / scale, dt) * scale

    return roll, one_step


def linear_row(train: np.ndarray, test: np.ndarray, masses: bool) -> dict:
    roll, one_step = linear_ph_fit(train, 1.0 / HZ, masses)
    d = train.shape[1] // 2
    error = np.linalg.norm(one_step(test[:-1]) - test[1:], axis=1).mean()
    identity = np.linalg.norm(test[:-1] - test[1:], axis=1).mean()
    predicted = roll(test[0], len(test) - 1)
    return {
        "one_step_share": float(error / identity),
        "rollout_rms_px": float(np.sqrt(np.mean((predicted[:, :d] - test[:, :d]) ** 2))),
    }


def write(path: str, states: np.ndarray) -> None:
    with h5py.File(path, "w") as f:
        f["states"] = states[None].astype(np.float64)
        f.attrs["dt"] = 1.0 / HZ


def phctl(*args) -> str:
    p = subprocess.run([sys.executable, "-m", "phctl", *map(str, args)], capture_output=True, text=True,
                       env={**os.environ, "PHCTL_COMPILATION_CACHE": "off"})  # fmt: skip
    if p.returncode != 0:
        raise RuntimeError(p.stderr)
    return p.stdout


def evaluate(work: str, label: str, flags: list[str], steps: int, d: int) -> dict:
    store = os.path.join(work, "store")
    start = time.perf_counter()
    digest = phctl("train", "--data", f"{work}/train.h5", "--steps", steps, "--store", store, "-q", *flags).split()[-1]
    out = f"{work}/pred-{label}.h5"
    seconds = time.perf_counter() - start
    metrics = json.loads(
        phctl("rollout", digest, "--data", f"{work}/test.h5", "--store", store, "--json", "--out", out)
    )
    with h5py.File(out) as f, h5py.File(f"{work}/test.h5") as g:
        error = f["states"][0, :, :d] - g["states"][0, :, :d]
    return {
        "one_step_share": metrics["one_step_error"] / metrics["identity_one_step_error"],
        "rollout_rms_px": float(np.sqrt(np.mean(error**2))),
        "train_seconds": seconds,
    }


VARIANTS = {  # name: (label, phctl train flags)
    "default": ("default", []),
    "raw": ("raw units", ["--units", "raw"]),
    "val": ("val 0.2", ["--val-fraction", "0.2"]),
    "refine": ("val 0.2, refine", ["--val-fraction", "0.2", "--refine", "1000"]),
    "velocities": ("--velocities", ["--velocities"]),
    "quadratic": ("--quadratic", ["--quadratic"]),
    "no-quadratic": ("--no-quadratic", ["--no-quadratic"]),
    "quadratic-best": ("--quadratic, val 0.2, keep best", ["--quadratic", "--val-fraction", "0.2", "--keep", "best"]),
    "quadratic-h16": ("--quadratic --horizon 16", ["--quadratic", "--horizon", "16"]),
    "h16-best": ("--horizon 16, val 0.2, keep best", ["--horizon", "16", "--val-fraction", "0.2", "--keep", "best"]),
}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=20000)
    ap.add_argument("--systems", default="a,c")
    ap.add_argument("--units", type=float, default=100.0)
    ap.add_argument("--variants", default="default,raw,val,refine", help=f"of {', '.join(VARIANTS)}")
    ap.add_argument("--velocities-on", default="", help="systems whose every variant adds --velocities (b)")
    args = ap.parse_args()
    rows = []
    for key in args.systems.split(","):
        name, rhs, x0, samples = SYSTEMS[key]
        states = recording(rhs, x0, samples, args.units)
        cut = int(round(0.8 * len(states)))
        for masses in (False, True) if len(x0) > 2 else (False,):
            label = "linear PH, LM" + (", learned masses" if masses else "")
            rows.append(
                {"system": f"({key}) {name}", "fit": label, **linear_row(states[:cut], states[cut - 1 :], masses)}
            )
            print(json.dumps(rows[-1]), flush=True)
        with tempfile.TemporaryDirectory() as work:
            write(f"{work}/train.h5", states[:cut])
            write(f"{work}/test.h5", states[cut - 1 :])
            for label, flags in (VARIANTS[v] for v in args.variants.split(",")):
                if key in args.velocities_on.split(",") and "--velocities" not in flags:
                    flags, label = [*flags, "--velocities"], f"{label}, --velocities"
                r = evaluate(work, label.replace(" ", "-"), flags, args.steps, len(x0) // 2)
                rows.append({"system": f"({key}) {name}", "fit": f"phctl, {label}", **r})
                print(json.dumps(rows[-1]), flush=True)
    print(f"{'system':<26} {'fit':<44} {'one-step share':>15} {'rollout RMS (px)':>17} {'train s':>8}")
    for r in rows:
        seconds = f"{r['train_seconds']:>8.1f}" if "train_seconds" in r else ""
        print(f"{r['system']:<26} {r['fit']:<44} {r['one_step_share']:>15.3f} {r['rollout_rms_px']:>17.2f} {seconds}")


if __name__ == "__main__":
    main()

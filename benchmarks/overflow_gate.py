"""How sharp the tanks' overflow must be for the 1.5x target: the true cascaded-tanks model of
benchmarks/hidden.py with its hard overflow replaced by a smooth gate of the inflow, as an
input-affine port-Hamiltonian model could hold it (G(x) u, passive for any G), integrated by SciPy
on the validation record from its true start.

The gate s(x1) = sigmoid((x1 - 10 V) / w) takes a share s of the pump's inflow off the upper
tank and sends k5 of it into the lower one: dx1 = (1 - s) k4 u - k1 sqrt(x1), dx2 = k2 sqrt(x1) -
k3 sqrt(x2) + k5 s k4 u. As w -> 0 this is the plant (the upper level settles where the gated
inflow equals the outflow, and the spill is k5 times the excess). Printed per width w: the
lower level's simulation RMS against the true plant and against the noisy record (the true
model's own is the noise, about 0.0199 V; the target is 1.5x that).

    PYTHONPATH=. python benchmarks/overflow_gate.py [--widths 0.01,0.03,0.05,0.1,0.3]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from helpers.hidden_plants import TANK_TOP, TANKS, simulate, tanks  # noqa: E402


def gated_field(width: float):
    """The tanks' vector field with the overflow as a gate of the inflow, ``width`` volts wide."""

    def field(x, u):
        x1, x2 = np.maximum(x, 0.0)
        share = 1.0 / (1.0 + np.exp(-(x1 - TANK_TOP) / width))
        inflow = TANKS["k4"] * max(u[0], 0.0)
        upper = (1.0 - share) * inflow - TANKS["k1"] * np.sqrt(x1)
        return np.array([upper, TANKS["k2"] * np.sqrt(x1) - TANKS["k3"] * np.sqrt(x2) + TANKS["k5"] * share * inflow])

    return field


def rk4(field, x0: np.ndarray, u: np.ndarray, dt: float, substeps: int) -> np.ndarray:
    """The states [T+1, n] of classical RK4 with ``substeps`` steps per sample (phctl's models
    take one), the input held over each sample."""
    xs, h = [np.asarray(x0, float)], dt / substeps
    for ut in u:
        x = xs[-1]
        for _ in range(substeps):
            k1 = field(x, ut)
            k2 = field(x + h / 2 * k1, ut)
            k3 = field(x + h / 2 * k2, ut)
            k4 = field(x + h * k3, ut)
            x = x + h / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        xs.append(x)
    return np.stack(xs)


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--widths", default="0.01,0.03,0.05,0.1,0.3", help="gate widths w in volts")
    args = parser.parse_args()
    val = tanks(T=1024, seed=1)
    noise = float(np.sqrt(np.mean((val.states[:, 1] - val.measured[:, 0]) ** 2)))
    print(f"the true model against the record (the noise): {noise:.4f} V")
    print("| gate width w | integrated by | lower level RMS against the plant | against the record | ratio to the noise | upper level's highest |")  # fmt: skip
    print("| ---: | --- | ---: | ---: | ---: | ---: |")
    for width in (float(w) for w in args.widths.split(",")):
        field = gated_field(width)
        runs = {"SciPy (LSODA)": simulate(field, val.states[0], val.controls, val.dt, method="LSODA", tol=1e-8)}
        for substeps in (1, 4):
            with np.errstate(all="ignore"):  # a gate too sharp for the step diverges: reported, not raised
                runs[f"RK4, {substeps} step{'s' if substeps > 1 else ''} per sample"] = rk4(
                    field, val.states[0], val.controls, val.dt, substeps
                )
        for how, states in runs.items():
            plant = np.sqrt(np.mean((states[:, 1] - val.states[:, 1]) ** 2))
            record = np.sqrt(np.mean((states[:, 1] - val.measured[:, 0]) ** 2))
            print(
                f"| {width:g} V | {how} | {plant:.4f} V | {record:.4f} V | {record / noise:.2f}x | {np.nanmax(states[:, 0]):.3f} V |"
            )


if __name__ == "__main__":
    main()

"""A linkage recorded by its encoders alone (``train --velocities --mass configuration --hidden 2``)
against the same arm with its velocities measured too, on SciPy's two-link arm
(tests/helpers/two_link.py: the default arm, 16 runs of 2 s at 0.01 s to train on, 4 held-out
runs of 1.5 s under other torques; angles rounded to a 12-bit encoder; the measured velocities
with noise 0.01 rad/s).

Per model: the whole command's time (in this process, compilation included), the held-out
runs' simulation RMS of each angle over each run whole (``phctl rollout --out``: the
angles-only model from its estimated start, the other from the measured first state) against
the true angles, and for the angles-only model the RMS of its hidden coordinates against the
true velocities over the first 0.5 s and over the whole runs, with no change of coordinates:
dq/dt = v holds exactly in the model, so its hidden coordinates are the velocities themselves.
The true model's row is the encoder's rounding alone (the true angles against the recorded ones).
A third model is the two-link kind on the angles alone (``--structure-of two-link-arm --hidden
2``: the kind's velocities form with its known input map), and for each model the learned
M(q)'s largest relative error at the visited configurations, as learned (what a known input map
fixes) and up to the common scale c the data leave free otherwise.

    PYTHONPATH=. python benchmarks/hidden_velocities.py [--steps 300] [--seed 0]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import h5py
import numpy as np
from timing import phctl_stdout

from phctl.io.models import load_model
from phctl.io.store import open_store

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from helpers.two_link import Arm, Sensors, recording  # noqa: E402

DT = 0.01


def write(path: Path, states: np.ndarray, controls: np.ndarray, names: list[str]) -> str:
    """The interchange contract by h5py: states, controls, dt and the coordinates' names (and
    which are velocities, where the file holds them)."""
    with h5py.File(path, "w") as f:
        f["states"], f["controls"] = states, controls
        f.attrs["dt"] = DT
        f.attrs["coordinates"] = json.dumps(names)
        if len(names) == 4:
            f.attrs["velocities"] = np.array([2, 3], np.int64)
    return str(path)


def rms(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.sqrt(np.mean((a - b) ** 2, axis=(0, 1)))


def mass_errors(model, q: np.ndarray) -> tuple[float, float]:
    """The learned M(q)'s largest relative (Frobenius) error against the true arm's at the
    configurations ``q`` [S, 2]: as learned, and after the least-squares common scale c (which
    only a known input map fixes)."""
    import equinox as eqx
    import jax
    import jax.numpy as jnp

    states = jnp.asarray(np.concatenate([q, np.zeros_like(q)], 1), jnp.float32)
    learned = np.asarray(eqx.filter_jit(lambda m, s: jax.vmap(m.mass_matrix)(s))(model, states), np.float64)
    true = Arm().mass(q)
    c = float(np.sum(learned * true) / np.sum(learned * learned))
    norm = np.linalg.norm(true, axis=(1, 2))
    learned_error, scaled_error = (
        float(np.max(np.linalg.norm(k * learned - true, axis=(1, 2)) / norm)) for k in (1.0, c)
    )
    return learned_error, scaled_error


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--steps", type=int, default=300)
    parser.add_argument("--seed", type=int, default=0, help="the networks' seed")
    args = parser.parse_args()
    sensors = Sensors(velocity_noise=0.01)
    x, u, _ = recording(Arm(), 16, 200, DT, seed=0, sensors=sensors)
    xt, ut, true = recording(Arm(), 4, 150, DT, seed=1, sensors=sensors)
    linkage = ["--velocities", "--mass", "configuration", "--periodic", "0,1"]
    common = ["--steps", str(args.steps), "--seed", str(args.seed), "-q"]
    hidden = ["--hidden", "2", "--horizon", "64", "--val-fraction", "0.2", "--keep", "best"]
    rows = [("true model (the encoder's rounding)", None, rms(xt[..., :2], true[..., :2]), None, None)]
    q = x[..., :2].reshape(-1, 2)[::7]
    with tempfile.TemporaryDirectory() as d:
        st = str(Path(d) / "st")
        cases = (
            ("angles only, " + " ".join([*linkage, *hidden]), x[..., :2], xt[..., :2], ["q1", "q2"], [*linkage, *hidden]),
            ("angles only, --structure-of two-link-arm " + " ".join(hidden), x[..., :2], xt[..., :2], ["q1", "q2"],
             ["--structure-of", "two-link-arm", *hidden]),
            ("angles and velocities, " + " ".join(linkage), x, xt, ["q1", "q2", "v1", "v2"], linkage),
        )  # fmt: skip
        for name, train, held, names, flags in cases:
            data = write(Path(d) / f"train{len(names)}.h5", train, u, names)
            test = write(Path(d) / f"test{len(names)}.h5", held, ut, names)
            start = time.perf_counter()
            digest = phctl_stdout("train", "--data", data, *common, *flags, "--store", st).split()[-1]
            seconds = time.perf_counter() - start
            out = Path(d) / f"pred{len(names)}.h5"
            phctl_stdout("rollout", digest, "--data", test, "--store", st, "--out", str(out), "--json")
            with h5py.File(out) as f:
                predicted = np.asarray(f["states"])
                hidden_states = np.asarray(f["hidden_states"]) if "hidden_states" in f else None
            velocity = None
            if hidden_states is not None:
                velocity = (rms(hidden_states[:, :51], true[:, :51, 2:]), rms(hidden_states, true[..., 2:]))
            mass = mass_errors(load_model(open_store(st), digest), q)
            rows.append((name, seconds, rms(predicted[..., :2], true[..., :2]), velocity, mass))
    print(f"steps {args.steps}, seed {args.seed}; held-out: 4 runs of 150 steps")
    print(
        "| model | command time | angles' simulation RMS (q1, q2), rad | hidden - true velocity RMS, first 0.5 s"
        " / whole, rad/s | M(q)'s largest relative error: as learned / up to the common scale |"
    )
    print("| --- | ---: | ---: | ---: | ---: |")
    for name, seconds, angles, velocity, mass in rows:
        time_text = "" if seconds is None else f"{seconds:.0f} s"
        v_text = "" if velocity is None else " / ".join(", ".join(f"{a:.4f}" for a in v) for v in velocity)
        m_text = "" if mass is None else f"{mass[0]:.3f} / {mass[1]:.3f}"
        print(f"| {name} | {time_text} | {angles[0]:.4f}, {angles[1]:.4f} | {v_text} | {m_text} |")


if __name__ == "__main__":
    main()

"""Which mass should `--velocities` learn? diagonal, constant and configuration, in one run.

Two recordings phctl did not simulate (scipy), in angles or positions and velocities:

- arm: the two-link arm of tests/helpers/two_link.py (parameters unlike the kind's defaults),
  driven at both joints by multisine torques, 100 Hz, angles rounded by a 12-bit encoder,
  velocities with noise 0.01 rad/s; 16 runs of 2 s to train, 4 held-out runs of 1.5 s.
- masses: the two unequal masses joined by a spring of benchmarks/measured.py (an existing
  velocity example, one body per coordinate: its mass is constant and diagonal), unforced,
  20 Hz, positions and velocities with noise 0.005; 16 runs of 3 s, 4 held out.

For each, `phctl train --velocities` (the library's workflows.train, defaults otherwise) with
`--mass diagonal | constant | configuration`, and on the arm `configuration --input-map
identity` too; the figures are the RMS of the angle (position) error of rollouts over 0.5 s
windows of the held-out runs (every 0.25 s, from the true state, driven by the recorded
torques) and the train time. The reference on the arm is the standard rigid-body
identification: torques linear in the base parameters (a, b, c, the two gravity terms, the
two viscous frictions) fitted by least squares to the same training data (accelerations from
central differences of the measured velocities), rolled out by RK4 at the same step.

    python benchmarks/linkages.py [--steps 3000] [--systems arm,masses] [--variants diagonal,constant,configuration]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.integrate import solve_ivp

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from helpers.two_link import Arm, Sensors, recording, write  # noqa: E402
from measured import two_masses  # noqa: E402

WINDOW_S = 0.5


def masses_recording(runs: int, steps: int, dt: float, seed: int, noise: float = 0.005):
    rng = np.random.default_rng(seed)
    true = []
    for _ in range(runs):
        x0 = rng.uniform(-1, 1, 4)
        sol = solve_ivp(two_masses, (0, steps * dt), x0, t_eval=np.arange(steps + 1) * dt, rtol=1e-10, atol=1e-12)
        true.append(sol.y.T)
    true = np.asarray(true)
    return true + rng.normal(0.0, noise, true.shape), np.zeros((runs, steps, 0)), true


def window_rms(predict, true: np.ndarray, u: np.ndarray, dt: float) -> float:
    """RMS of the first half of the state (angles, positions) over every 0.5 s window from the true state."""
    window = round(WINDOW_S / dt)
    errors = []
    for start in range(0, true.shape[1] - window, window // 2):
        pred = predict(true[:, start], u[:, start : start + window])
        errors.append(np.mean((pred[:, 1:, :2] - true[:, start + 1 : start + window + 1, :2]) ** 2))
    return float(np.sqrt(np.mean(errors)))


def phctl_row(work: Path, system: str, variant: str, steps: int, dt: float, true, u) -> dict:
    import jax.numpy as jnp

    import phctl
    from phctl import workflows
    from phctl.models import ModelForm

    mass, _, known = variant.partition("+")
    form = ModelForm(
        velocities=True,
        mass=mass,  # type: ignore[arg-type]  # one of MassKind, from the variant's name
        periodic="0,1" if system == "arm" else None,
        input_map="identity" if known else None,
    )
    name = f"{system}-{variant.replace('+', '-')}"
    start = time.perf_counter()
    workflows.train(
        work / f"{system}.h5",
        form=form,
        options=phctl.TrainOptions(steps=steps),
        name=name,
        store=work / "store",
    )
    seconds = time.perf_counter() - start
    st = phctl.Store(work / "store")
    model = phctl.load_model(st, st.resolve(name))

    def predict(x0, controls):
        return np.asarray(
            phctl.predict_trajectories(model, jnp.asarray(x0, jnp.float32), jnp.asarray(controls, jnp.float32), dt)
        )

    return {"system": system, "model": variant, "rms_0.5s": window_rms(predict, true, u, dt), "train_s": seconds}


def rigid_body_row(x: np.ndarray, u: np.ndarray, dt: float, true, ut) -> dict:
    """Least squares of the torques on the base parameters theta = (a, b, c, k1, k2, b1, b2)."""
    start = time.perf_counter()
    q, qd = x[:, :, :2], x[:, :, 2:]
    qdd = (qd[:, 2:] - qd[:, :-2]) / (2 * dt)  # at samples 1..T-1
    q, qd = q[:, 1:-1], qd[:, 1:-1]
    tau = 0.5 * (u[:, :-1] + u[:, 1:])  # the torque around each sample (held over each step)
    c2, s2 = np.cos(q[..., 1]), np.sin(q[..., 1])
    s1, s12 = np.sin(q[..., 0]), np.sin(q[..., 0] + q[..., 1])
    zero = np.zeros_like(c2)
    row1 = np.stack(
        [
            qdd[..., 0],
            2 * c2 * qdd[..., 0] + c2 * qdd[..., 1] - s2 * (2 * qd[..., 0] * qd[..., 1] + qd[..., 1] ** 2),
            qdd[..., 1],
            s1,
            s12,
            qd[..., 0],
            zero,
        ],
        -1,
    )
    row2 = np.stack(
        [zero, c2 * qdd[..., 0] + s2 * qd[..., 0] ** 2, qdd[..., 0] + qdd[..., 1], zero, s12, zero, qd[..., 1]], -1
    )
    Y = np.concatenate([row1.reshape(-1, 7), row2.reshape(-1, 7)])
    theta = np.linalg.lstsq(Y, np.concatenate([tau[..., 0].ravel(), tau[..., 1].ravel()]), rcond=None)[0]
    seconds = time.perf_counter() - start
    a, b, c, k1, k2, b1, b2 = theta

    def field(x, tau):
        q, qd = x[..., :2], x[..., 2:]
        c2, s2 = np.cos(q[..., 1]), np.sin(q[..., 1])
        M = np.stack([np.stack([a + 2 * b * c2, c + b * c2], -1), np.stack([c + b * c2, c + 0 * c2], -1)], -2)
        rest = np.stack(
            [
                -b * s2 * (2 * qd[..., 0] * qd[..., 1] + qd[..., 1] ** 2)
                + k1 * np.sin(q[..., 0])
                + k2 * np.sin(q[..., 0] + q[..., 1])
                + b1 * qd[..., 0],
                b * s2 * qd[..., 0] ** 2 + k2 * np.sin(q[..., 0] + q[..., 1]) + b2 * qd[..., 1],
            ],
            -1,
        )
        return np.concatenate([qd, np.linalg.solve(M, (tau - rest)[..., None])[..., 0]], -1)

    def predict(x0, controls):
        out = [x0]
        for k in range(controls.shape[1]):
            x, w = out[-1], controls[:, k]
            k1_ = field(x, w)
            k2_ = field(x + 0.5 * dt * k1_, w)
            k3_ = field(x + 0.5 * dt * k2_, w)
            k4_ = field(x + dt * k3_, w)
            out.append(x + dt / 6 * (k1_ + 2 * k2_ + 2 * k3_ + k4_))
        return np.stack(out, 1)

    return {
        "system": "arm",
        "model": "rigid-body least squares",
        "rms_0.5s": window_rms(predict, true, ut, dt),
        "train_s": seconds,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--systems", default="arm,masses")
    parser.add_argument("--variants", default="diagonal,constant,configuration")
    args = parser.parse_args()
    work = Path(tempfile.mkdtemp(prefix="phctl-linkages-"))
    rows = []
    for system in args.systems.split(","):
        if system == "arm":
            dt = 0.01
            x, u, _ = recording(Arm(), 16, 200, dt, seed=0, sensors=Sensors(velocity_noise=0.01))
            _, ut, true = recording(Arm(), 4, 150, dt, seed=1, sensors=Sensors(velocity_noise=0.01))
            write(work / "arm.h5", x, u, dt)
            variants = [*args.variants.split(","), "configuration+identity"]
            rows.append(rigid_body_row(x, u, dt, true, ut))
            print(json.dumps(rows[-1]), flush=True)
        else:
            dt = 0.05
            x, u, _ = masses_recording(16, 60, dt, seed=0)
            _, ut, true = masses_recording(4, 60, dt, seed=1)
            write(work / "masses.h5", x, u, dt)
            variants = args.variants.split(",")
        for variant in variants:
            rows.append(phctl_row(work, system, variant, args.steps, dt, true, ut))
            print(json.dumps(rows[-1]), flush=True)
    print("\n| system | model | angle RMS, 0.5 s windows | train s |\n| --- | --- | --- | --- |")
    for r in rows:
        print(f"| {r['system']} | {r['model']} | {r['rms_0.5s']:.4f} | {r['train_s']:.1f} |")


if __name__ == "__main__":
    main()

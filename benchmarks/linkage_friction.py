"""Coulomb friction in R: the learned R without and with `--friction coulomb`, against the truth.

scipy's two-link arm (tests/helpers/two_link.py) with viscous b = (0.08, 0.05) and Coulomb
torques mu = (0.3, 0.2) turned smoothly over delta = 0.05 rad/s, 16 runs of 2 s at 100 Hz,
12-bit encoders, velocity noise 0.01; `--velocities --mass configuration --input-map identity
--dissipation-diagonal --periodic 0,1` (the known input map fixes R's scale), trained without
and with `--friction coulomb`. Prints, for each, the learned joint friction R_p = M R' M (R' on
the velocities) at q = 0, v1 = v2 = v, against the true b + mu / sqrt(v^2 + delta^2); the
learned Coulomb parameters (mu, delta); the train time; and the angle RMS of rollouts over
0.5 s windows of 4 held-out runs (from the true state, driven by the recorded torques), with
the true model (the same scipy arm's own equations, RK4 at the same step) as the floor.

    python benchmarks/linkage_friction.py [STEPS] [none,coulomb]
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import equinox as eqx
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from helpers.two_link import Arm, Sensors, recording, write  # noqa: E402
from linkages import window_rms  # noqa: E402

import phctl  # noqa: E402
from phctl import workflows  # noqa: E402
from phctl.models import ModelForm  # noqa: E402

SPEEDS = [0.0, 0.02, 0.05, 0.1, 0.3, 1.0, 2.0]


def true_rollout(arm: Arm, dt: float):
    """RK4 of the scipy arm's own equations (q, dq/dt) at the data's step: the floor of the RMS."""

    def predict(x0, controls):
        out = [np.asarray(x0, float)]
        for k in range(controls.shape[1]):
            rows = []
            for x, tau in zip(out[-1], controls[:, k]):

                def f(x, tau=tau):
                    return np.concatenate([x[2:], arm.acceleration(x[:2], x[2:], tau)])

                k1 = f(x)
                k2 = f(x + 0.5 * dt * k1)
                k3 = f(x + 0.5 * dt * k2)
                k4 = f(x + dt * k3)
                rows.append(x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4))
            out.append(np.asarray(rows))
        return np.stack(out, 1)

    return predict


def main() -> None:
    steps = int(sys.argv[1]) if len(sys.argv) > 1 else 2000
    frictions = sys.argv[2].split(",") if len(sys.argv) > 2 else ["none", "coulomb"]
    work, dt = Path(tempfile.mkdtemp(prefix="phctl-friction-")), 0.01
    arm = Arm(mu1=0.3, mu2=0.2, delta=0.05)
    x, u, _ = recording(arm, 16, 200, dt, seed=0, sensors=Sensors(velocity_noise=0.01))
    _, ut, true = recording(arm, 4, 150, dt, seed=1, sensors=Sensors(velocity_noise=0.01))
    write(work / "f.h5", x, u, dt)
    print(f"true model (RK4 of the arm's equations): angle RMS {window_rms(true_rollout(arm, dt), true, ut, dt):.4f}")
    tables = {}
    for friction in frictions:
        form = ModelForm(
            velocities=True,
            mass="configuration",
            periodic="0,1",
            input_map="identity",
            dissipation_diagonal=True,
            friction=friction,  # type: ignore[arg-type]  # one of FrictionKind, from the command line
        )
        start = time.perf_counter()
        workflows.train(work / "f.h5", form=form, options=phctl.TrainOptions(steps=steps), name=friction,
                        store=work / "st")  # fmt: skip
        seconds = time.perf_counter() - start
        st = phctl.Store(work / "st")
        model = phctl.load_model(st, st.resolve(friction))

        @eqx.filter_jit
        def joint_friction(x, model=model):
            M = model.mass_matrix(x)
            return jnp.diag(M @ model.dissipation(x)[2:, 2:] @ M)

        def predict(x0, controls, model=model):
            return np.asarray(
                phctl.predict_trajectories(model, jnp.asarray(x0, jnp.float32), jnp.asarray(controls, jnp.float32), dt)
            )

        rms = window_rms(predict, true, ut, dt)
        learned = model.coulomb_friction()
        said = "" if learned is None else f", learned mu {np.round(learned[0], 3)}, delta {np.round(learned[1], 4)}"
        print(f"--friction {friction}: train {seconds:.1f} s, angle RMS {rms:.4f}{said}", flush=True)
        tables[friction] = [np.asarray(joint_friction(jnp.asarray([0.0, 0.0, v, v], jnp.float32))) for v in SPEEDS]
    head = " | ".join(f"{f} R_p {i}" for f in frictions for i in (1, 2))
    print(f"\n| v | {head} | true 1 | true 2 |\n| --- |{' --- |' * (2 * len(frictions) + 2)}")
    for k, v in enumerate(SPEEDS):
        got = " | ".join(f"{tables[f][k][i]:.3f}" for f in frictions for i in (0, 1))
        true_r = [b + mu / np.sqrt(v**2 + arm.delta**2) for b, mu in ((arm.b1, arm.mu1), (arm.b2, arm.mu2))]
        print(f"| {v:.2f} | {got} | {true_r[0]:.3f} | {true_r[1]:.3f} |", flush=True)


if __name__ == "__main__":
    main()

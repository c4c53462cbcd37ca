"""Can the learned R represent a joint's smooth Coulomb friction (R growing as |v| goes to 0)?

scipy's two-link arm (tests/helpers/two_link.py) with viscous b = (0.08, 0.05) and Coulomb
torques mu = (0.3, 0.2) turned smoothly over delta = 0.05 rad/s, 16 runs of 2 s at 100 Hz,
12-bit encoders, velocity noise 0.01; `--velocities --mass configuration --input-map identity
--dissipation-diagonal --periodic 0,1` (the known input map fixes R's scale). Prints the learned
joint friction R_p = M R' M (R' on the velocities) at q = 0, v1 = v2 = v, against the true
b + mu / sqrt(v^2 + delta^2).

    python benchmarks/linkage_friction.py [STEPS]
"""

from __future__ import annotations

import sys
import tempfile
from pathlib import Path

import equinox as eqx
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from helpers.two_link import Arm, Sensors, recording, write  # noqa: E402

import phctl  # noqa: E402
from phctl import workflows  # noqa: E402
from phctl.models import ModelForm  # noqa: E402


def main() -> None:
    steps = int(sys.argv[1]) if len(sys.argv) > 1 else 2000
    work, dt = Path(tempfile.mkdtemp(prefix="phctl-friction-")), 0.01
    arm = Arm(mu1=0.3, mu2=0.2, delta=0.05)
    x, u, _ = recording(arm, 16, 200, dt, seed=0, sensors=Sensors(velocity_noise=0.01))
    write(work / "f.h5", x, u, dt)
    form = ModelForm(
        velocities=True, mass="configuration", periodic="0,1", input_map="identity", dissipation_diagonal=True
    )
    workflows.train(work / "f.h5", form=form, options=phctl.TrainOptions(steps=steps), name="f", store=work / "st")
    st = phctl.Store(work / "st")
    model = phctl.load_model(st, st.resolve("f"))

    @eqx.filter_jit
    def joint_friction(x):
        M = model.mass_matrix(x)
        return jnp.diag(M @ model.dissipation(x)[2:, 2:] @ M)

    print("| v | learned R_p 1 | learned R_p 2 | true 1 | true 2 |\n| --- | --- | --- | --- | --- |")
    for v in [0.0, 0.02, 0.05, 0.1, 0.3, 1.0, 2.0]:
        got = np.asarray(joint_friction(jnp.asarray([0.0, 0.0, v, v], jnp.float32)))
        true = [b + mu / np.sqrt(v**2 + arm.delta**2) for b, mu in ((arm.b1, arm.mu1), (arm.b2, arm.mu2))]
        print(f"| {v:.2f} | {got[0]:.3f} | {got[1]:.3f} | {true[0]:.3f} | {true[1]:.3f} |", flush=True)


if __name__ == "__main__":
    main()

"""A kind of part with its momentum hidden (``train --structure-of KIND --hidden 1``) against a
plain ``--hidden 1`` model, on SciPy's mass-spring-damper with only its position measured
(tests/helpers/hidden_plants.py: m = k = 1, c = 0.3, noise 0.01, 400 samples at 0.1 s; the
validation record driven by another multisine).

Per model: the validation record's simulation RMS (``phctl rollout``) and how closely the learned
H's dependence on the measured position is the spring's k q^2 / 2, up to the scale and offset the
data leave free: R^2 of H(q, p0) against q^2 over the estimation record's range of q, at p0 = 0
and 1 (1 at every p0 for a separable H of the right shape).

    PYTHONPATH=. python benchmarks/hidden_kind.py [--steps 300]
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
from timing import phctl_stdout

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from helpers.hidden_plants import msd, r_squared  # noqa: E402

from phctl.io.models import load_model  # noqa: E402
from phctl.io.store import open_store  # noqa: E402


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--steps", type=int, default=300)
    args = parser.parse_args()
    train, val = msd(T=400, seed=0), msd(T=400, seed=1)
    q = np.linspace(train.states[:, 0].min(), train.states[:, 0].max(), 41)
    print("| model | validation simulation RMS | R^2 of H(q, 0) on q^2 | R^2 of H(q, 1) on q^2 |")
    print("| --- | ---: | ---: | ---: |")
    with tempfile.TemporaryDirectory() as d:
        st = str(Path(d) / "st")
        est, held = train.write(Path(d) / "est.h5"), val.write(Path(d) / "val.h5")
        for name, flags in (
            ("structure-of spring-mass-damper:b=0.3", ["--structure-of", "spring-mass-damper:b=0.3"]),
            ("plain", []),
        ):
            common = ("--hidden", "1", "--horizon", "32", "--width", "8", "--val-fraction", "0.2", "--keep", "best")
            digest = phctl_stdout(
                "train", "--data", str(est), *common, "--steps", str(args.steps), "--store", st, "-q", *flags
            ).split()[-1]
            rms = json.loads(
                phctl_stdout("rollout", digest, "--data", str(held), "--store", st, "--json").splitlines()[-1]
            )["simulation_rms"][0]
            model = load_model(open_store(st), digest)
            r2 = []
            for p0 in (0.0, 1.0):
                states = jnp.stack([q, np.full_like(q, p0)], 1).astype(np.float32)
                r2.append(r_squared(np.asarray(jax.vmap(model.hamiltonian)(states)), (q**2)[:, None]))
            print(f"| {name} | {rms:.4f} | {r2[0]:.5f} | {r2[1]:.5f} |")


if __name__ == "__main__":
    main()

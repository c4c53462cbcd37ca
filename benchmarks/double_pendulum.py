"""A real double pendulum: `--mass configuration` against `--mass diagonal` on held-out parts.

../shared/data/double_pendulum.csv (README there): two trials of a freely swinging double
pendulum tracked by a camera, about 100 Hz with gaps, angles and the tracker's velocities. It
is imported as a user would (workflows.import_csv, `phctl import-csv ... --trajectory trial`);
the first three quarters of each trial train (`phctl train --velocities --periodic 0,1 --mass
...`, the library's workflows.train, defaults otherwise), the last quarter is held out. On the
held-out parts: the one-step RMS of the angles, and the RMS of the angle error of rollouts at
horizons 0.1 to 0.5 s, from the measured state every 5 samples, each step of its recorded
length (the gaps too), against the measured angles. The motion is chaotic: short horizons only.

    PYTHONPATH=. python benchmarks/double_pendulum.py [--steps 3000] [--variants diagonal,configuration]

A variant MASS:MASS_FEATURES gives M(q)'s network MASS_FEATURES features (`--mass-features`;
configuration:0 is the MLP of before it).
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import h5py
import numpy as np

CSV = Path(__file__).resolve().parents[2] / "shared" / "data" / "double_pendulum.csv"
HORIZONS_S = (0.1, 0.2, 0.3, 0.4, 0.5)
EVERY = 5  # samples between rollout starts


def split(source: Path, train: Path) -> list[tuple[np.ndarray, np.ndarray]]:
    """The first three quarters of each trial of ``source`` written to ``train`` (states and
    times, ragged by ``lengths``); the held-out last quarters as (states, times)."""
    with h5py.File(source) as f:
        states, times = np.asarray(f["states"]), np.asarray(f["time"])
        lengths = np.asarray(f["lengths"]) if "lengths" in f else np.full(len(states), states.shape[1])
    parts, held = [], []
    for x, t, n in zip(states, times, lengths):
        cut = int(0.75 * n)
        parts.append((x[:cut], t[:cut]))
        held.append((x[cut:n], t[cut:n]))
    longest = max(len(x) for x, _ in parts)
    with h5py.File(train, "w") as f:
        f["states"] = np.stack([np.pad(x, ((0, longest - len(x)), (0, 0)), constant_values=np.nan) for x, _ in parts])
        f["time"] = np.stack([np.pad(t, (0, longest - len(t)), constant_values=np.nan) for _, t in parts])
        f["lengths"] = np.array([len(x) for x, _ in parts], np.int64)
        f.attrs["dt"] = float(np.mean(np.concatenate([np.diff(t) for _, t in parts])))
        f.attrs["coordinates"] = json.dumps(["theta1", "theta2", "omega1", "omega2"])
        f.attrs["velocities"] = np.array([2, 3], np.int64)
    return held


def scores(model, held: list[tuple[np.ndarray, np.ndarray]]) -> dict:
    """One-step and per-horizon RMS of the angles over the held-out parts."""
    import jax
    import jax.numpy as jnp

    from phctl.integrate import rk4_rollout

    @jax.jit
    def roll(x0, dts):
        return jax.vmap(lambda x, h: rk4_rollout(model.vector_field, x, jnp.zeros((h.shape[0], 0)), h))(x0, dts)

    out = {}
    steps = {"one_step": 1, **{f"{h:.1f}s": round(h / 0.01) for h in HORIZONS_S}}
    for name, k in steps.items():
        errors = []
        for x, t in held:
            starts = np.arange(0, len(x) - k, EVERY if k > 1 else 1)
            x0 = jnp.asarray(x[starts], jnp.float32)
            dts = jnp.asarray(np.stack([np.diff(t[s : s + k + 1]) for s in starts]), jnp.float32)
            pred = np.asarray(roll(x0, dts))[:, -1, :2]
            wrapped = np.mod(pred - x[starts + k, :2] + np.pi, 2 * np.pi) - np.pi
            errors.append(wrapped**2)
        out[name] = float(np.sqrt(np.mean(np.concatenate(errors))))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--variants", default="diagonal,configuration")
    parser.add_argument("--csv", type=Path, default=CSV)
    args = parser.parse_args()

    import phctl
    from phctl import workflows
    from phctl.models import ModelForm

    work = Path(tempfile.mkdtemp(prefix="phctl-double-pendulum-"))
    workflows.import_csv(args.csv, work / "dp.h5", time="t", states=["theta1", "theta2", "omega1", "omega2"],
                         trajectory="trial")  # fmt: skip
    held = split(work / "dp.h5", work / "train.h5")
    rows = []
    for variant in args.variants.split(","):
        mass, _, mass_features = variant.partition(":")
        form = ModelForm(
            velocities=True, mass=mass, periodic="0,1", mass_features=int(mass_features) if mass_features else None
        )  # type: ignore[arg-type]
        start = time.perf_counter()
        name = variant.replace(":", "-m")
        workflows.train(work / "train.h5", form=form, options=phctl.TrainOptions(steps=args.steps), name=name,
                        store=work / "store")  # fmt: skip
        seconds = time.perf_counter() - start
        st = phctl.Store(work / "store")
        rows.append({"model": variant, **scores(phctl.load_model(st, st.resolve(name)), held), "train_s": seconds})
        print(json.dumps(rows[-1]), flush=True)
    names = ["one_step", *(f"{h:.1f}s" for h in HORIZONS_S)]
    print("\n| model | " + " | ".join(names) + " | train s |\n|" + " --- |" * (len(names) + 2))
    for r in rows:
        print(f"| `--mass {r['model']}` | " + " | ".join(f"{r[k]:.4f}" for k in names) + f" | {r['train_s']:.0f} |")


if __name__ == "__main__":
    main()

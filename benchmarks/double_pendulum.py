"""A real double pendulum: `--mass configuration` against `--mass diagonal` on held-out parts.

../shared/data/double_pendulum.csv (README there): two trials of a freely swinging double
pendulum tracked by a camera, about 100 Hz with gaps, angles and the tracker's velocities. It
is imported as a user would (workflows.import_csv, `phctl import-csv ... --trajectory trial`);
the first three quarters of each trial train (`phctl train --velocities --periodic 0,1 --mass
...`, the library's workflows.train, defaults otherwise), the last quarter is held out. On the
held-out parts: the one-step RMS of the angles, and the RMS of the angle error of rollouts at
horizons 0.1 to 0.5 s, from the measured state every 5 samples, each step of its recorded
length (a gap, the tracker's dropped frames, in RK4 substeps no longer than 1.5 times the
median step, as `phctl rollout` takes it), against the measured angles. The motion is chaotic:
short horizons only.

    PYTHONPATH=. python benchmarks/double_pendulum.py [--steps 3000] [--variants diagonal,configuration,hidden] [--seeds 0,1,2] [--horizon K]

A variant MASS:MASS_FEATURES gives M(q)'s network MASS_FEATURES features (`--mass-features`;
configuration:0 is the MLP of before it). The variant ``hidden`` trains on the angles alone
(`--velocities --mass configuration --hidden 2 --hidden-samples 8 --horizon 16 --lr 1e-4
--val-fraction 0.2 --keep best`: the velocities hidden, as a recording by encoders alone) and is
scored from the same starts, each one's velocities estimated as `phctl rollout` does (the
encoder and Gauss-Newton on the 8 samples from it, `phctl.training.estimate_start`); its
horizons count from the last of those 8 samples, so that no predicted angle is one it was fitted to.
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
    """One-step and per-horizon RMS of the angles over the held-out parts. A model with hidden
    velocities starts from its estimate on the ``hidden_samples`` samples from each start, and is
    scored ``k`` steps after the last of them. One compiled rollout of the longest horizon from
    every start (steps of 0 past a part's end leave the state as it is), read at each horizon."""
    import jax
    import jax.numpy as jnp

    from phctl.integrate import max_step_of, rk4_rollout
    from phctl.training import estimate_start

    lead = model.config.hidden_samples - 1 if model.hidden else 0
    steps = {"one_step": 1, **{f"{h:.1f}s": round(h / 0.01) for h in HORIZONS_S}}
    longest = max(steps.values())

    bound = max_step_of(np.concatenate([np.diff(t) for _, t in held]))  # the gaps split, as `phctl rollout` does

    @jax.jit
    def roll(y, dts):
        def one(y, h):
            u = jnp.zeros((h.shape[0], 0))
            x0 = jnp.concatenate([y[0], estimate_start(model, y, u[:lead], h[:lead], max_step=bound)]) if lead else y[0]
            return rk4_rollout(model.vector_field, x0, u, h, max_step=bound)

        return jax.vmap(one)(y, dts)

    errors: dict[str, list] = {name: [] for name in steps}
    for x, t in held:
        x = x[:, :2] if model.hidden else x
        starts = np.arange(len(x) - 1 - lead)
        padded = np.concatenate([np.diff(t), np.zeros(lead + longest)])
        y = jnp.asarray(np.stack([x[s : s + lead + 1] for s in starts]), jnp.float32)
        dts = jnp.asarray(np.stack([padded[s : s + lead + longest] for s in starts]), jnp.float32)
        pred = np.asarray(roll(y, dts))[..., :2]
        for name, k in steps.items():
            chosen = starts[(starts < len(x) - k - lead) & ((starts % EVERY == 0) | (k == 1))]
            wrapped = np.mod(pred[chosen, lead + k] - x[chosen + lead + k, :2] + np.pi, 2 * np.pi) - np.pi
            errors[name].append(wrapped**2)
    return {name: float(np.sqrt(np.mean(np.concatenate(e)))) for name, e in errors.items()}


def angles_only(train: Path, out: Path) -> None:
    """``train`` with its velocities left out: the angles alone, as encoders record them."""
    with h5py.File(train) as f, h5py.File(out, "w") as g:
        g["states"], g["time"], g["lengths"] = (
            np.asarray(f["states"])[..., :2],
            np.asarray(f["time"]),
            np.asarray(f["lengths"]),
        )
        g.attrs["dt"] = f.attrs["dt"]
        g.attrs["coordinates"] = json.dumps(["theta1", "theta2"])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--steps", type=int, default=3000)
    parser.add_argument("--variants", default="diagonal,configuration")
    parser.add_argument("--csv", type=Path, default=CSV)
    parser.add_argument("--seeds", default="0", help="the networks' seeds, comma separated: one row each")
    parser.add_argument("--horizon", type=int, default=1, help="`--horizon K` of the measured-velocity variants")
    args = parser.parse_args()

    import phctl
    from phctl import workflows
    from phctl.errors import NumericalError
    from phctl.models import ModelForm

    work = Path(tempfile.mkdtemp(prefix="phctl-double-pendulum-"))
    workflows.import_csv(args.csv, work / "dp.h5", time="t", states=["theta1", "theta2", "omega1", "omega2"],
                         trajectory="trial")  # fmt: skip
    held = split(work / "dp.h5", work / "train.h5")
    rows = []
    for variant, seed in ((v, int(s)) for v in args.variants.split(",") for s in args.seeds.split(",")):
        mass, _, mass_features = variant.partition(":")
        data, hidden, val_fraction = work / "train.h5", None, 0.0
        options = phctl.TrainOptions(steps=args.steps, seed=seed, horizon=(args.horizon, args.horizon))
        if variant == "hidden":
            angles_only(work / "train.h5", work / "angles.h5")
            data, mass, hidden, val_fraction = work / "angles.h5", "configuration", 2, 0.2
            options = phctl.TrainOptions(steps=args.steps, horizon=(16, 16), learning_rate=1e-4, keep="best", seed=seed)
        form = ModelForm(
            velocities=True,
            mass=mass,  # type: ignore[arg-type]
            periodic="0,1",
            mass_features=int(mass_features) if mass_features else None,
            hidden=hidden,
            hidden_samples=8 if hidden else None,
        )
        start = time.perf_counter()
        name = f"{variant.replace(':', '-m')}-s{seed}"
        try:
            workflows.train(
                data, form=form, options=options, name=name, store=work / "store", val_fraction=val_fraction
            )
        except NumericalError as error:  # a row that says so, and the other rows still run
            print(json.dumps({"model": variant, "seed": seed, "diverged": str(error)}), flush=True)
            continue
        seconds = time.perf_counter() - start
        st = phctl.Store(work / "store")
        rows.append(
            {"model": variant, "seed": seed, **scores(phctl.load_model(st, st.resolve(name)), held), "train_s": seconds}
        )
        print(json.dumps(rows[-1]), flush=True)
    names = ["one_step", *(f"{h:.1f}s" for h in HORIZONS_S)]
    print("\n| model | seed | " + " | ".join(names) + " | train s |\n|" + " --- |" * (len(names) + 3))
    for r in rows:
        label = "angles only, `--hidden 2`" if r["model"] == "hidden" else f"`--mass {r['model']}`"
        print(f"| {label} | {r['seed']} | " + " | ".join(f"{r[k]:.4f}" for k in names) + f" | {r['train_s']:.0f} |")


if __name__ == "__main__":
    main()

"""A part learned inside an assembly (``train --within``) against the same part learned alone.

Three configurations, every recording simulated by scipy from its physics written out
(tests/helpers/assemblies.py), none by phctl:

- motor-arm: a DC motor drives a pendulum through a torsion shaft (motor and shaft known,
  the motor driven by a sine voltage); the arm learned inside, and alone from its own
  recording under a sine torque; both recomposed with another shaft (k 2 -> 3.5) and another
  motor (K 0.8 -> 1, R 1 -> 0.8, J 0.1 -> 0.15) and rolled out on scipy's data of that.
- chain-3: the middle of three spring-mass-dampers (the first mass driven); recomposed into a
  chain of other neighbours (the last mass driven).
- chain-10: the middle (part 5) of ten, the first mass driven; its vector field at the states of
  the part's own recording, inside against alone (issue 39's target: within 2x).

For each: the recomposed assembly's one-step share and rollout share (phctl rollout's), the
part's vector-field error on its own recording, and the train time inside against alone for the
same steps (target: at most k times, k the assembly's parts). One process, in-process workflows.

    python benchmarks/within.py [--steps 2000] [--width 16] [--seed 0] [--only motor-arm,chain-3,chain-10]
                                [--chain-forced 0|middle|0,middle]

``--chain-forced`` picks the chains' driven masses in their recordings (default: the first only).
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from helpers.assemblies import MassChain, MotorShaftArm, arm_data, chain_data, motor_arm_data  # noqa: E402
from helpers.reference_systems import simulate, write_h5  # noqa: E402

from phctl import workflows  # noqa: E402
from phctl.io.models import load_model  # noqa: E402
from phctl.io.store import Store  # noqa: E402
from phctl.models import ModelForm  # noqa: E402
from phctl.training import TrainOptions  # noqa: E402

ARM = "pendulum:m=0.3,l=0.5"


def _drift_error(model, field, states, controls) -> float:
    """The unforced vector field's (u = 0: what H and R give) mean error at the states of the
    part's own recording, over the true field's mean norm. G is learned only where the
    assembly drives the part's input, which these do not."""
    x, u = states[:, :-1].reshape(-1, states.shape[-1]), 0 * controls.reshape(-1, controls.shape[-1])
    ours = np.asarray(jax.vmap(model.vector_field)(jnp.asarray(x, jnp.float32), jnp.asarray(u, jnp.float32)))
    return float(np.mean(np.linalg.norm(ours - field(x, u), axis=-1)) / np.mean(np.linalg.norm(field(x, u), axis=-1)))


def _learn(work: Path, store: Path, args, *, within=None, part=None, data, alone, structure_of) -> dict:
    """Each way trained twice, ``args.seed`` (stored and scored) then ``args.seed + 1`` (unnamed):
    the first call's wall time includes compiling its programs, the second's is the steps and
    the linear start alone (the programs take the seed as an argument, so they are reused)."""
    form = ModelForm(width=args.width)
    out: dict = {"seconds": {}}
    for who in ("inside", "alone"):
        for offset in (0, 1):
            options = TrainOptions(steps=args.steps, seed=args.seed + offset)
            name = None if offset else ("inside" if who == "inside" else "lone")
            begun = time.perf_counter()
            if who == "inside":
                result = workflows.train_within(
                    data, within=within, part=part, form=form, options=options,
                    structure_of=structure_of, name=name, store=store,
                )  # fmt: skip
            else:
                result = workflows.train(
                    alone, form=form, options=options, structure_of=structure_of, name=name, store=store
                )
            out["seconds"][f"{who}_{'warm' if offset else 'cold'}"] = time.perf_counter() - begun
            if not offset:
                out[who] = result
    return out


def _recomposed(work: Path, store: Path, files: dict[str, str], data: Path) -> dict:
    out = {}
    for who, text in files.items():
        (work / f"{who}.toml").write_text(text)
        workflows.compose(spec=work / f"{who}.toml", name=f"o{who}", store=store)
        metrics = workflows.rollout(f"o{who}", data, store=store).metrics
        out[who] = {
            k: float(metrics[k]) for k in ("one_step_share", "rollout_share", "one_step_error", "rollout_error")
        }
    return out


def _row(name: str, parts: int, trained: dict, recomposed: dict | None, field_errors: dict) -> dict:
    seconds = trained["seconds"]
    row = {
        "configuration": name,
        "parts": parts,
        **{f"wall_seconds_{k}": v for k, v in seconds.items()},
        "warm_time_ratio": seconds["inside_warm"] / seconds["alone_warm"],
        **{f"drift_error_{k}": v for k, v in field_errors.items()},
        "identifiability_inside": trained["inside"].models[0].identifiability.free_directions,
    }
    if recomposed is not None:
        for who in ("inside", "alone"):
            for k, v in recomposed[who].items():
                row[f"{k}_{who}"] = v
    return row


def motor_arm(work: Path, args) -> dict:
    system, other, dt = MotorShaftArm(), MotorShaftArm(k=3.5, K=1.0, R=0.8, J=0.15), 0.02
    write_h5(work / "assembly.h5", *motor_arm_data(system, 16, 200, dt, 0), dt)
    arm_states, arm_controls = arm_data(system, 16, 200, dt, 1)
    write_h5(work / "arm.h5", arm_states, arm_controls, dt)
    write_h5(work / "other.h5", *motor_arm_data(other, 8, 200, dt, 2), dt)
    (work / "within.toml").write_text(system.file(""))
    store = work / "store"
    trained = _learn(work, store, args, within=work / "within.toml", part="arm", data=work / "assembly.h5",
                     alone=work / "arm.h5", structure_of=ARM)  # fmt: skip
    recomposed = _recomposed(
        work, store, {w: other.file(f'model = "{n}"') for w, n in (("inside", "inside"), ("alone", "lone"))},
        work / "other.h5",
    )  # fmt: skip
    assembly_states, assembly_controls = _part_slice(work / "assembly.h5", slice(3, 5), slice(1, 2))
    errors = {
        **{w: _drift_error(_model(store, w), system.pendulum, arm_states, arm_controls) for w in ("inside", "alone")},
        **{
            f"{w}_at_assembly_states": _drift_error(
                _model(store, w), system.pendulum, assembly_states, assembly_controls
            )
            for w in ("inside", "alone")
        },
    }
    return _row("motor-arm", 3, trained, recomposed, errors)


def _part_slice(path: Path, states: slice, controls: slice):
    """The part's coordinates and inputs in an assembly's recording: where the part moved inside it."""
    import h5py

    with h5py.File(path) as f:
        return np.asarray(f["states"])[..., states], np.asarray(f["controls"])[..., controls]


def _model(store: Path, who: str):
    st = Store(store)
    return load_model(st, st.resolve("inside" if who == "inside" else "lone"))


def chain(work: Path, args, k: int) -> dict:
    rng = np.random.default_rng(10 + k)
    masses, springs = tuple(rng.uniform(0.7, 1.3, k).round(2)), tuple(rng.uniform(0.8, 1.6, k).round(2))
    frictions = tuple(rng.uniform(0.1, 0.5, k).round(2))
    system, middle, dt = MassChain(masses, springs, frictions), k // 2, 0.05
    forced = [middle if f == "middle" else int(f) for f in args.chain_forced.split(",")]
    write_h5(work / "chain.h5", *chain_data(system, 16, 200, dt, 0, forced), dt)
    (work / "chain.toml").write_text(system.file(middle))
    x0, force = np.random.default_rng(3).uniform(-1, 1, (16, 2)), np.random.default_rng(4).uniform(-1, 1, (16, 1, 1))
    u = force * np.ones((1, 200, 1))
    alone_states = simulate(system.part_field(middle), x0, u, dt)
    write_h5(work / "alone.h5", alone_states, u, dt)
    store = work / "store"
    trained = _learn(work, store, args, within=work / "chain.toml", part=f"m{middle}", data=work / "chain.h5",
                     alone=work / "alone.h5", structure_of=system.spec(middle))  # fmt: skip
    assembly_states, assembly_controls = _part_slice(
        work / "chain.h5", slice(2 * middle, 2 * middle + 2), slice(middle, middle + 1)
    )
    field = system.part_field(middle)
    errors = {
        **{w: _drift_error(_model(store, w), field, alone_states, u) for w in ("inside", "alone")},
        **{
            f"{w}_at_assembly_states": _drift_error(_model(store, w), field, assembly_states, assembly_controls)
            for w in ("inside", "alone")
        },
    }
    recomposed = None
    if k == 3:
        other = MassChain((0.7, masses[1], 1.5), (2.0, springs[1], 0.6), (0.1, frictions[1], 0.4))
        write_h5(work / "other.h5", *chain_data(other, 8, 200, dt, 4, [2]), dt)
        files = {w: other.file(middle, n) for w, n in (("inside", "inside"), ("alone", "lone"))}
        recomposed = _recomposed(work, store, files, work / "other.h5")
    return _row(f"chain-{k}", k, trained, recomposed, errors)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--width", type=int, default=16)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--only", default="motor-arm,chain-3,chain-10")
    ap.add_argument(
        "--chain-forced", default="0", help="the chains' driven masses: indices or 'middle', comma-separated"
    )
    args = ap.parse_args()
    runs = {"motor-arm": motor_arm, "chain-3": lambda w, a: chain(w, a, 3), "chain-10": lambda w, a: chain(w, a, 10)}
    begun = time.perf_counter()
    for name in args.only.split(","):
        with tempfile.TemporaryDirectory() as tmp:
            row = runs[name](Path(tmp), args)
        print(json.dumps({k: round(v, 5) if isinstance(v, float) else v for k, v in row.items()}), flush=True)
    print(f"# {time.perf_counter() - begun:.0f} s in all", flush=True)


if __name__ == "__main__":
    main()

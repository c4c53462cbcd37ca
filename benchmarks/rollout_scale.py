"""`phctl rollout` of a 1,000-part chain end to end, against the compiled rollout alone.

    python benchmarks/rollout_scale.py [--parts 1000] [--trajectories 4] [--steps 1000] [--repeats 3]
                                       [--work DIR] [--no-mixed]

Builds everything through the CLI in a fresh store (under ``--work``, default a temporary
directory): two submodels trained for a few steps on small simulated sets (the weights do
not matter for speed), the paper-style chain (submodel 1 x (parts - 1), then submodel 2,
``coupling = "chain"``) composed by ``phctl compose --spec``, and test data simulated from
the same file (``--trajectories`` x ``--steps``, sine forces). Then it times

- ``phctl rollout CHAIN --data TEST.h5 --json`` end to end in fresh processes with the
  compilation cache off (best of ``--repeats``), and
- in this process: reading the file, loading the model, the compiled rollout alone
  (``predict_trajectories``, best of ``--repeats`` after a compiling call), the one-step
  metric compiled, and ``evaluate`` whole (its first call, which compiles, and compiled),

and prints the budget of issue 12 (end to end at most 2 x compiled rollout + 3 s) and
whether it is met. Unless ``--no-mixed``, it also builds a system file of ``--parts``
named parts of three kinds, learned and known (Duffing and linear masses, each joined to
the next by a known spring), and checks that it composes and rolls out (timed once each).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from timing import PHCTL, best_of, process_env, process_seconds

S1 = "spring-mass-damper:m=1,k=1.2,b=1.7"
S2 = "spring-mass-damper:m=1,k=1.5,b=1.7"
DUFFING = "duffing:m=1,k=1.2,a=0.5,b=0.3"
LINEAR = "spring-mass-damper:m=1,k=1.5,b=0.3,law=linear"


def phctl(env: dict[str, str], *args: object) -> str:
    """Run phctl (setup, untimed); its stdout, or exit with its stderr."""
    done = subprocess.run([*PHCTL, *map(str, args)], capture_output=True, text=True, env=env)
    if done.returncode != 0:
        sys.exit(f"phctl {' '.join(map(str, args))} failed ({done.returncode}):\n{done.stderr}")
    return done.stdout


def chain_file(path: Path, parts: int) -> None:
    path.write_text(
        'coupling = "chain"\n'
        f'[[subsystem]]\nspec = "{S1}"\nmodel = "sub1"\ncount = {parts - 1}\n'
        f'[[subsystem]]\nspec = "{S2}"\nmodel = "sub2"\n'
    )


def mixed_file(path: Path, parts: int) -> None:
    """Duffing mass, spring, linear mass, spring, ...: the masses learned, the springs known."""
    kinds = [("d", DUFFING, "duffing1"), ("s", "spring:k=2", None), ("l", LINEAR, "linear1"), ("t", "spring:k=2", None)]
    lines, names = [], []
    for i in range(parts):
        prefix, spec, model = kinds[i % 4]
        names.append(f"{prefix}{i // 4}")
        lines += ["[[part]]", f'name = "{names[-1]}"', f'spec = "{spec}"']
        lines.append(f'model = "{model}"' if model else "known = true")
    for i in range(1, parts, 2):  # spring i twists at the velocity of the mass before it, minus the next one's
        lines += ["[[connect]]", f'a = "{names[i]}.dq"', f'b = "{names[i - 1]}.p"', "gain = 1.0"]
        if i + 1 < parts:
            lines += ["[[connect]]", f'a = "{names[i]}.dq"', f'b = "{names[i + 1]}.p"', "gain = -1.0"]
    path.write_text("\n".join(lines) + "\n")


def timed(fn) -> float:
    start = time.perf_counter()
    fn()
    return time.perf_counter() - start


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--parts", type=int, default=1000)
    ap.add_argument("--trajectories", type=int, default=4)
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--work", type=Path, default=None, help="keep the files here (default: a temporary directory)")
    ap.add_argument("--no-mixed", action="store_true", help="skip the system file of named parts")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        work = args.work or Path(tmp)
        work.mkdir(parents=True, exist_ok=True)
        run(args, work.resolve())


def run(args, work: Path) -> None:
    env = process_env({"PHCTL_STORE": str(work / "store")})
    os.environ["PHCTL_STORE"] = env["PHCTL_STORE"]
    t0 = time.perf_counter()
    for name, spec, extra in (("s1", S1, []), ("s2", S2, ["--control", "sine", "--seed", "1"])):
        phctl(env, "simulate", work / f"{name}.h5", "-s", spec, "--trajectories", 4, "--steps", 50, *extra)
    for name, data in (("sub1", "s1"), ("sub2", "s2")):
        phctl(env, "train", "--data", work / f"{data}.h5", "--steps", 10, "--name", name, "-q")
    chain_file(work / "chain.toml", args.parts)
    phctl(env, "compose", "--spec", work / "chain.toml", "--name", "chain")
    test = work / "test.h5"
    phctl(env, "simulate", test, "--spec", work / "chain.toml", "--trajectories", args.trajectories,
          "--steps", args.steps, "--control", "sine")  # fmt: skip
    print(f"built the {args.parts}-part chain and its test data in {time.perf_counter() - t0:.0f} s", file=sys.stderr)

    mixed = None
    if not args.no_mixed:
        for name, spec in (("duffing1", DUFFING), ("linear1", LINEAR)):
            phctl(env, "simulate", work / f"{name}.h5", "-s", spec, "--trajectories", 4, "--steps", 50,
                  "--control", "sine")  # fmt: skip
            phctl(env, "train", "--data", work / f"{name}.h5", "--structure-of", spec, "--steps", 10,
                  "--name", name, "-q")  # fmt: skip
        mixed_file(work / "mixed.toml", args.parts)
        phctl(env, "simulate", work / "mixed.h5", "--spec", work / "mixed.toml", "--trajectories", args.trajectories,
              "--steps", args.steps, "--control", "sine")  # fmt: skip
        compose_s = process_seconds([*PHCTL, "compose", "--spec", work / "mixed.toml", "--name", "mixed"], env=env)
        start = time.perf_counter()
        out = phctl(env, "rollout", "mixed", "--data", work / "mixed.h5", "--json")
        mixed_rollout_s = time.perf_counter() - start
        metrics = json.loads(out.strip().splitlines()[-1])
        mixed = (compose_s, mixed_rollout_s, metrics)

    # In this process: the pieces.
    import jax
    import jax.numpy as jnp
    import numpy as np

    from phctl.io.hdf5 import read_trajectories
    from phctl.io.models import load_models
    from phctl.io.store import open_store
    from phctl.metrics import evaluate, one_step_error, predict_trajectories

    read_s = timed(lambda: read_trajectories(test))
    traj = read_trajectories(test)
    store = open_store(work / "store")
    load_s = timed(lambda: load_models(store, ["chain"]))
    (model,) = load_models(store, ["chain"])[1]
    states = jnp.asarray(traj.states, jnp.float32)
    controls = jnp.asarray(traj.controls_or_zeros(model.control_dim), jnp.float32)
    dt = jnp.float32(traj.dt)
    r = args.repeats

    def rollout():
        return predict_trajectories(model, states[:, 0], controls, dt)

    rollout_first, _ = best_of(rollout, 1)
    rollout_s, _ = best_of(rollout, r)
    one_step_first, _ = best_of(lambda: one_step_error(model, states, controls, dt), 1)
    one_step_s, _ = best_of(lambda: one_step_error(model, states, controls, dt), r)
    host_states, host_controls = np.asarray(traj.states, np.float32), traj.controls_or_zeros(model.control_dim)
    host_controls = np.asarray(host_controls, np.float32)
    evaluate_first, _ = best_of(lambda: evaluate(model, host_states, host_controls, traj.dt)[1], 1)
    evaluate_s, _ = best_of(lambda: evaluate(model, host_states, host_controls, traj.dt)[1], r)

    # End to end, as a user runs it.
    imports_s = process_seconds([sys.executable, "-c", "import phctl.workflows.rollouts"], repeats=r)
    e2e = process_seconds([*PHCTL, "rollout", "chain", "--data", test, "--json"], env=env, repeats=r)
    budget = 2 * rollout_s + 3

    rows = [
        ("`phctl rollout` end to end, fresh process, cache off", e2e),
        ("compiled rollout alone (`predict_trajectories`)", rollout_s),
        ("budget: 2 x compiled rollout + 3 s", budget),
        ("  start-up: `python -c 'import phctl.workflows.rollouts'`", imports_s),
        ("  read the HDF5 file (`phctl rollout` reads it while JAX imports)", read_s),
        ("  load the model from the store", load_s),
        ("  rollout: first call (compiles) - compiled", rollout_first - rollout_s),
        ("  one-step metric, compiled", one_step_s),
        ("  one-step metric: first call - compiled", one_step_first - one_step_s),
        ("  `evaluate`, compiled (the rollout scoring its prediction, and the data's metrics beside it)", evaluate_s),
        ("  `evaluate`: first call - compiled", evaluate_first - evaluate_s),
    ]
    print("| measure | s |\n| --- | ---: |")
    for label, value in rows:
        print(f"| {label} | {value:.2f} |")
    print(f"\nbudget {'met' if e2e <= budget else 'NOT met'}: {e2e:.2f} s end to end against {budget:.2f} s")
    if mixed is not None:
        compose_s, mixed_rollout_s, metrics = mixed
        print(
            f"mixed system file of {args.parts} named parts (Duffing and linear masses learned, springs known): "
            f"compose {compose_s:.1f} s, rollout {mixed_rollout_s:.1f} s end to end; one-step error "
            f"{metrics['one_step_error']:.4g} (identity {metrics['identity_one_step_error']:.4g}), "
            f"max power violation {metrics['max_power_violation']:.3g}"
        )
    print(
        f"{args.parts} parts, {args.trajectories} trajectories x {args.steps} RK4 steps, float32, best of {r}; "
        f"{jax.devices()[0].device_kind}, jax {jax.__version__}, {os.cpu_count()} CPUs, "
        f"load average {os.getloadavg()[0]:.1f} at the end"
    )


if __name__ == "__main__":
    main()

"""phctl train: fit a PHNN submodel to one subsystem's trajectories and store it."""

from __future__ import annotations

import contextlib
from pathlib import Path
from typing import Annotated

import typer

from ..errors import UsageError
from .common import (
    NameOption,
    StoreOption,
    X64Option,
    check_name_early,
    emit,
    native_stdout_to_stderr,
    note,
    warn,
    with_precision,
)


def train(
    data: Annotated[Path, typer.Option("--data", help="Training trajectories (HDF5).")],
    test: Annotated[
        Path | None, typer.Option("--test", help="Held-out trajectories: evaluated at the end and recorded.")
    ] = None,
    steps: Annotated[int, typer.Option(help="Optimiser steps.")] = 20_000,
    batch_size: Annotated[int, typer.Option(help="Transitions per minibatch.")] = 32,
    lr: Annotated[float, typer.Option("--lr", help="Adam learning rate.")] = 1e-3,
    seed: Annotated[int, typer.Option(help="Seed of initialisation and minibatches.")] = 0,
    schedule: Annotated[
        str, typer.Option(help="Learning rate: cosine (from --lr down to 0) or constant (the paper's).")
    ] = "cosine",
    eval_every: Annotated[int, typer.Option(help="Also evaluate --test every N steps (0: only at the end).")] = 0,
    width: Annotated[int, typer.Option(help="Hidden units per MLP layer.")] = 32,
    depth: Annotated[int, typer.Option(help="Hidden layers per MLP.")] = 2,
    activation: Annotated[str, typer.Option(help="tanh, softplus, relu or gelu.")] = "tanh",
    dissipation: Annotated[str, typer.Option(help="R(x): mlp, constant or none.")] = "mlp",
    input_matrix: Annotated[str, typer.Option("--input", help="G(x): constant, mlp or none.")] = "constant",
    structure: Annotated[
        str, typer.Option(help="J: canonical ([[0,I],[-I,0]] for (q..., p...)) or interleaved ((q1,p1,q2,p2,...)).")
    ] = "canonical",
    structure_file: Annotated[
        Path | None, typer.Option(help="A skew-symmetric J (.npy) instead of --structure.")
    ] = None,
    dissipation_on: Annotated[
        str | None,
        typer.Option(
            help="Coordinates R acts on: momenta (the p of each (q, p) pair), all (the paper's choice), or 0-based "
            "state indices like 1,3; R's other rows and columns are zero. Default: momenta; all with --structure-file.",
            show_default=False,
        ),
    ] = None,
    dissipation_diagonal: Annotated[
        bool,
        typer.Option(
            "--dissipation-diagonal", help="R diagonal: each coordinate's losses separate (e.g. a DC motor's)."
        ),
    ] = False,
    hamiltonian: Annotated[
        str,
        typer.Option(
            help="H: general (one MLP of x) or separable (V(q) + T(p), two MLPs; with --structure-file: first half "
            "of the state, second half)."
        ),
    ] = "general",
    input_on: Annotated[
        str, typer.Option(help="Coordinates G's inputs act on: all, momenta or state indices like 1,3.")
    ] = "all",
    checkpoint_every: Annotated[int, typer.Option(help="Save a checkpoint in the store every N steps (0: never).")] = 0,
    resume: Annotated[
        bool, typer.Option("--resume", help="Continue from this run's checkpoint, if there is one.")
    ] = False,
    name: NameOption = None,
    store: StoreOption = None,
    quiet: Annotated[bool, typer.Option("--quiet", "-q", help="No progress bar.")] = False,
    x64: X64Option = False,
    seeds: Annotated[
        str | None,
        typer.Option(
            help="Train an ensemble in one program, one model per seed: '0-9' or '1,4,7'. "
            "Each model equals its --seed run bit for bit; --name NAME names them NAME-SEED."
        ),
    ] = None,
    vectorize: Annotated[
        bool,
        typer.Option(
            "--vectorize",
            help="With --seeds: one vmapped computation for all members "
            "(faster; each differs from its --seed run by float32 rounding).",
        ),
    ] = False,
    devices: Annotated[
        str | None,
        typer.Option(
            help="Devices to use, N or 'all': --seeds members are shared out among them, "
            "a single model's minibatches are split (equal up to float32 rounding). "
            "On a CPU-only host the cores become devices. [default: one; for --seeds "
            "without --vectorize, one per member up to the device or core count]"
        ),
    ] = None,
    distributed: Annotated[
        bool,
        typer.Option(
            "--distributed",
            help="Join a multi-host run (one process per host, e.g. "
            "'srun phctl train --distributed ...'); --devices then counts every host's "
            "devices [default: all]. Process 0 writes the store.",
        ),
    ] = False,
) -> None:
    """Train a port-Hamiltonian neural network; the last stdout line is its hash (one line per seed with --seeds)."""
    seed_list = parse_seeds(seeds) if seeds is not None else None
    if vectorize and seed_list is None:
        raise UsageError("--vectorize needs --seeds")
    from ..parallel import (
        core_count,
        request_devices,
        request_one_thread_for_small_steps,
    )  # imports jax: after the checks

    if distributed:
        from ..parallel import start_distributed

        start_distributed()
        devices = devices or "all"
        quiet = quiet or jax_process_index() != 0
    if devices is None and seed_list is not None and not vectorize:
        # Members are bit-identical however they are shared out, so an ensemble uses the
        # hardware there is: one device per member up to the device (on a CPU: core) count.
        devices = "auto"
        count = min(core_count(), len(seed_list))
        request_devices(count)
        one_device = count == 1
    else:
        request_devices(devices)
        one_device = devices in (None, "1") or (devices == "all" and core_count() == 1)
    if one_device:
        request_one_thread_for_small_steps(batch_size * (len(seed_list) if vectorize else 1))
    with native_stdout_to_stderr() if distributed else contextlib.nullcontext():
        results = train_models(
            data,
            test=test,
            steps=steps,
            batch_size=batch_size,
            lr=lr,
            seeds=[seed] if seed_list is None else seed_list,
            ensemble=seed_list is not None,
            vectorize=vectorize,
            devices=devices,
            schedule=schedule,
            eval_every=eval_every,
            width=width,
            depth=depth,
            activation=activation,
            dissipation=dissipation,
            input_matrix=input_matrix,
            structure=structure,
            structure_file=structure_file,
            dissipation_on="auto" if dissipation_on is None else dissipation_on,
            dissipation_diagonal=dissipation_diagonal,
            hamiltonian=hamiltonian,
            input_on=input_on,
            name=name,
            store=store,
            quiet=quiet,
            checkpoint_every=checkpoint_every,
            resume=resume,
            x64=x64,
        )
    for digest, _ in results:  # empty on the processes of a multi-host run other than process 0
        emit(digest)


def jax_process_index() -> int:
    import jax

    return jax.process_index()


def parse_seeds(text: str) -> list[int]:
    """'0-9' or '1,4,7' or '0-3,8' as a list of distinct seeds, in the order given."""
    seeds: list[int] = []
    try:
        for part in text.split(","):
            first, dash, last = part.strip().partition("-")
            lo = int(first)
            hi = int(last) if dash else lo
            if lo < 0 or hi < lo:
                raise ValueError
            seeds.extend(range(lo, hi + 1))
    except ValueError:
        raise UsageError(f"--seeds takes seeds >= 0 like '0-9' or '1,4,7', got {text!r}") from None
    if len(set(seeds)) != len(seeds):
        raise UsageError(f"--seeds {text!r} names a seed twice")
    if len(seeds) > 4096:
        raise UsageError(f"--seeds {text!r} asks for {len(seeds)} models; at most 4096 at once")
    return seeds


def run_train(data: Path, *, seed=0, **kwargs) -> tuple[str, dict]:
    """Train, store and optionally name one submodel; returns (hash, provenance)."""
    return train_models(data, seeds=[seed], **kwargs)[0]


@with_precision
def train_models(
    data: Path,
    *,
    seeds: list[int],
    ensemble=False,
    vectorize=False,
    devices=None,
    test=None,
    steps=20_000,
    batch_size=32,
    lr=1e-3,
    schedule="cosine",
    eval_every=0,
    width=32,
    depth=2,
    activation="tanh",
    dissipation="mlp",
    input_matrix="constant",
    structure="canonical",
    structure_file=None,
    dissipation_on="auto",
    dissipation_diagonal=False,
    hamiltonian="general",
    input_on="all",
    name=None,
    store=None,
    quiet=False,
    checkpoint_every=0,
    resume=False,
    x64=False,
) -> list[tuple[str, dict]]:
    """Train one model per seed (as an ensemble in one program if ``ensemble``), store and
    optionally name them; returns (hash, provenance) per seed."""
    names = [f"{name}-{s}" for s in seeds] if name is not None and ensemble else [name] * len(seeds)
    for n in set(names):
        check_name_early(n)
    seed = seeds[0]
    from ..io.hdf5 import read_trajectories
    from ..phnn import PHNNConfig
    from ..training import TrainOptions
    from .common import as_compute_dtype, check_data_matches, load_matrix, open_store

    options = TrainOptions(steps=steps, batch_size=batch_size, learning_rate=lr, seed=seed, schedule=schedule)
    train_data = read_trajectories(data)
    test_data = read_trajectories(test) if test is not None else None
    J = load_matrix(structure_file, "structure") if structure_file is not None else None
    config = PHNNConfig(
        state_dim=train_data.state_dim,
        control_dim=train_data.control_dim,
        width=width,
        depth=depth,
        activation=activation,
        dissipation=dissipation,
        input=input_matrix,
        structure="custom" if J is not None else structure,
        hamiltonian=hamiltonian,
        dissipation_on=dissipation_on,
        dissipation_diagonal=dissipation_diagonal,
        input_on=input_on,
    )
    st = open_store(store)

    import dataclasses
    import time

    import jax.numpy as jnp
    import numpy as np

    from ..io.models import encode_phnn
    from ..metrics import identity_one_step_error, one_step_error
    from ..parallel import device_mesh
    from ..training import init_model
    from ..training import train as fit

    if devices == "auto":
        import jax

        devices = min(len(jax.devices()), len(seeds))
    mesh = device_mesh(devices)
    if mesh is not None and not ensemble and mesh.devices.flat[0].platform == "cpu":
        warn(
            "on a CPU, one model's minibatches split over devices train slower than on one device (every "
            "step waits for a cross-device sum); there --devices pays off for --seeds ensembles"
        )
    model = init_model(config, seed, J=J)
    if test_data is not None:
        check_data_matches(model, test_data, test)
    x, u, xn = as_compute_dtype(*train_data.transitions(), x64=x64)
    evaluate = None
    if test_data is not None:
        ts, tu = as_compute_dtype(test_data.states, test_data.controls_or_zeros(config.control_dim), x64=x64)
        ts, tu, tdt = jnp.asarray(ts), jnp.asarray(tu), jnp.asarray(test_data.dt, ts.dtype)
        evaluate = lambda m: one_step_error(m, ts, tu, tdt)  # noqa: E731

    from ..errors import InvalidInputError
    from ..io.checkpoints import checkpoint_key, load_checkpoint, remove_checkpoint, save_checkpoint
    from ..training import initial_ensemble_state, initial_state

    if checkpoint_every < 0 or eval_every < 0:
        raise InvalidInputError("--checkpoint-every and --eval-every must be >= 0")
    determinants = {"dtype": "float64"} if x64 else {}
    if ensemble:  # exact members do not depend on the devices; vmapped ones depend on their company
        determinants["seeds"] = list(seeds)
        if vectorize:
            determinants["vectorized_on_devices"] = 1 if mesh is None else mesh.size
    key = checkpoint_key(
        data=train_data.content_hash(),
        config=config.to_json(),
        options=options.to_json(),
        structure=None if J is None else J.tolist(),
        test=None if test_data is None else test_data.content_hash(),
        eval_every=eval_every,
        **determinants,
    )
    models = [model] + [init_model(config, s, J=J) for s in seeds[1:]] if ensemble else [model]
    like = initial_ensemble_state(models, options) if ensemble else initial_state(model, options)
    state = load_checkpoint(st, key, like) if resume else None
    if resume:
        note(f"resuming from step {state.step}" if state else "no checkpoint of this run found: starting at step 0")
    from ..parallel import is_writer

    def save(state):  # every process takes part in gathering the state; process 0 writes it
        if is_writer():
            save_checkpoint(st, key, state)

    start = time.perf_counter()
    with _progress(options.steps, quiet, 0 if state is None else state.step) as on_block:
        if ensemble:
            from ..training import train_ensemble

            results = train_ensemble(
                models,
                (x, u, xn),
                train_data.dt,
                options,
                seeds,
                evaluate=evaluate,
                eval_every=eval_every,
                on_block=on_block,
                mesh=mesh,
                vectorize=vectorize,
                resume=state,
                checkpoint_every=checkpoint_every,
                on_checkpoint=save,
            )
        else:
            results = [
                fit(
                    model,
                    (x, u, xn),
                    train_data.dt,
                    options,
                    evaluate=evaluate,
                    eval_every=eval_every,
                    on_block=on_block,
                    resume=state,
                    checkpoint_every=checkpoint_every,
                    on_checkpoint=save,
                    mesh=mesh,
                )
            ]
    elapsed = time.perf_counter() - start
    # What could make a model differ from its plain --seed run is recorded (and so changes its hash).
    extra = {}
    if vectorize:
        extra["ensemble"] = {"vectorized_with_seeds": list(seeds)}
    if mesh is not None and not ensemble:
        extra["minibatch_split_over_devices"] = mesh.size

    states_c, controls_c = as_compute_dtype(
        train_data.states, train_data.controls_or_zeros(config.control_dim), x64=x64
    )
    states_c, controls_c = jnp.asarray(states_c), jnp.asarray(controls_c)
    dt_c = jnp.asarray(train_data.dt, states_c.dtype)
    base = {
        "data_sha256": train_data.content_hash(),
        "data_shape": list(train_data.states.shape),
        "dt": train_data.dt,
        "saw_input": bool(np.any(train_data.driven_inputs())),
    }
    identity_train = float(identity_one_step_error(train_data.states))
    identity_test = None if test_data is None else float(identity_one_step_error(test_data.states))
    from ..identifiability import check_model

    objects, suggestions = [], []
    for s, result in zip(seeds, results):
        final_train = float(one_step_error(result.model, states_c, controls_c, dt_c))
        identifiability, fix = check_model(result.model, train_data.states)
        suggestions.append((identifiability, fix))
        provenance = {
            **base,
            "training": dataclasses.replace(options, seed=s).to_json(),
            "losses": {"train_one_step_error": final_train, "train_identity_one_step_error": identity_train},
            "history": result.history,
            "identifiability": identifiability.to_json(),
            **extra,
        }
        if test_data is not None:
            provenance["test_sha256"] = test_data.content_hash()
            provenance["losses"]["test_one_step_error"] = result.history[-1]["test_error"]
            provenance["losses"]["test_identity_one_step_error"] = identity_test
        objects.append((encode_phnn(result.model, provenance), provenance))
    if not is_writer():
        return []
    with st.lock():
        out = []
        for n, (blob, provenance) in zip(names, objects):
            digest = st.put(blob)
            if n:
                st.set_ref(n, digest)
            out.append((digest, provenance))
    remove_checkpoint(st, key)
    for s, (digest, provenance) in zip(seeds, out):
        losses = provenance["losses"]
        summary = f"seed {s}: {digest[:12]}" if ensemble else f"trained {options.steps} steps in {elapsed:.1f} s"
        summary += f"; train one-step error {losses['train_one_step_error']:.3g}"
        if test_data is not None:
            summary += f", test one-step error {losses['test_one_step_error']:.3g}"
        note(summary + (f"; named {name}" if name and not ensemble else ""))
    worst = max(suggestions, key=lambda pair: pair[0].free_directions)  # one line for an ensemble too
    if not worst[0].identifiable:
        warn(identifiability_warning(*worst))
    if ensemble:
        note(
            f"trained {len(seeds)} models of {options.steps} steps in {elapsed:.1f} s in one program"
            + (f" on {mesh.size} devices" if mesh is not None else "")
            + (f"; named {names[0]} .. {names[-1]}" if name else "")
        )
    return out


def identifiability_warning(identifiability, fix: dict | None) -> str:
    """One line: how many directions the energy is free in, and the flags that would pin it."""
    line = (
        f"the learned energy is not identifiable from this part's data: {identifiability.free_directions} "
        "free direction(s) of (H, R) fit it equally at first order, so composites built on it can be wrong"
    )
    if fix is None:
        return line + "; restrict R (--dissipation-on, --dissipation-diagonal) or H (--hamiltonian separable)"
    flags = " ".join(
        f"--{k.replace('_', '-')}" if v is True else f"--{k.replace('_', '-')} {v}" for k, v in fix.items()
    )
    return line + f"; retrain with {flags}"


class _progress:
    """A rich progress bar on stderr, fed one history entry per compiled block."""

    def __init__(self, total: int, quiet: bool, start: int = 0):
        self.total, self.quiet, self.start = total, quiet, start

    def __enter__(self):
        if self.quiet:
            return None
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

        from .common import stderr_console

        self.progress = Progress(
            TextColumn("training"),
            BarColumn(),
            MofNCompleteColumn(),
            TextColumn("{task.fields[info]}"),
            TimeElapsedColumn(),
            console=stderr_console(),
            transient=False,
        )
        self.progress.__enter__()
        self.task = self.progress.add_task("train", total=self.total, completed=self.start, info="compiling")

        def on_block(entry):
            info = f"loss {entry['train_loss']:.3e}"
            if "test_error" in entry:
                info += f"  test {entry['test_error']:.3e}"
            self.progress.update(self.task, completed=entry["step"], info=info)

        return on_block

    def __exit__(self, *exc):
        if not self.quiet:
            self.progress.__exit__(*exc)
        return False

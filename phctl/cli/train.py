"""phctl train: fit a PHNN submodel to one subsystem's trajectories and store it."""

from __future__ import annotations

import contextlib
from pathlib import Path
from typing import Annotated

import typer

from ..models import (
    ActivationKind,
    ChosenStructure,
    DissipationKind,
    FrictionKind,
    HamiltonianKind,
    InputKind,
    MassKind,
    ModelForm,
    UnitsMode,
)
from ..training import Keep, Schedule
from .console import ConsoleReporter, emit, native_stdout_to_stderr
from .options import (
    ARCHITECTURE,
    TRAINING,
    NameOption,
    QuietOption,
    StoreOption,
    X64Option,
    parse_horizon,
    parse_seeds,
)


def train(
    data: Annotated[Path, typer.Option("--data", help="Training trajectories (HDF5).")],
    test: Annotated[
        Path | None, typer.Option("--test", help="Held-out trajectories: evaluated at the end and recorded.")
    ] = None,
    steps: Annotated[int, typer.Option(help="Optimiser steps.")] = TRAINING["steps"],
    batch_size: Annotated[int, typer.Option(help="Transitions per minibatch.")] = TRAINING["batch_size"],
    lr: Annotated[float, typer.Option("--lr", help="Adam learning rate.")] = TRAINING["learning_rate"],
    seed: Annotated[int, typer.Option(help="Seed of initialisation and minibatches.")] = TRAINING["seed"],
    schedule: Annotated[
        Schedule,
        typer.Option(help="Learning rate: cosine (from --lr down to 0) or constant (the paper's)."),
    ] = TRAINING["schedule"],
    eval_every: Annotated[
        int,
        typer.Option(help="Also evaluate --test (and validate) every N steps (0: only at the end; validation: 1000)."),
    ] = 0,
    horizon: Annotated[
        str,
        typer.Option(
            help="Train on windows of K steps: roll out K RK4 steps from each window's first state under the "
            "recorded controls and penalise every predicted state (1: the one-step loss); FIRST:LAST grows K "
            "by doubling, in equal shares of the steps."
        ),
    ] = "1",
    val_fraction: Annotated[
        float,
        typer.Option(
            help="Hold out this share of the trajectories (whole ones; with too few trajectories, the last share "
            "of each one's transitions) and validate on them between blocks."
        ),
    ] = 0.0,
    keep: Annotated[
        Keep,
        typer.Option(help="With --val-fraction: store the model of the best validation error, or the last."),
    ] = TRAINING["keep"],
    patience: Annotated[
        int, typer.Option(help="With --val-fraction: stop after N validations without improvement (0: never).")
    ] = TRAINING["patience"],
    refine: Annotated[
        int,
        typer.Option(
            min=0,
            help="After Adam: at most N full-batch L-BFGS iterations on the same loss, keeping the model of the "
            "lowest validation error (needs --val-fraction; one model at a time).",
        ),
    ] = 0,
    bootstrap: Annotated[
        bool,
        typer.Option(
            "--bootstrap",
            help="Draw minibatches from a resample of the data (with replacement), one per seed: bagging, "
            "for more diverse --seeds members.",
        ),
    ] = TRAINING["bootstrap"],
    units: Annotated[
        UnitsMode,
        typer.Option(
            help="standardise: the networks see the data standardised by the training data's scale per "
            "coordinate, time scale and input scale (docs/units.md); raw: the values as they are; auto: "
            "standardise where a coordinate's RMS or the time scale lies outside [0.1, 10].",
        ),
    ] = "auto",
    width: Annotated[int, typer.Option(help="Hidden units per MLP layer.")] = ARCHITECTURE["width"],
    depth: Annotated[int, typer.Option(help="Hidden layers per MLP.")] = ARCHITECTURE["depth"],
    activation: Annotated[ActivationKind, typer.Option(help="The MLPs' activation.")] = ARCHITECTURE["activation"],
    dissipation: Annotated[
        DissipationKind, typer.Option(help="R(x): an MLP of x, a constant, or none.")
    ] = ARCHITECTURE["dissipation"],
    input_matrix: Annotated[
        InputKind | None,
        typer.Option(
            "--input",
            help="G(x): a constant, an MLP of x, or none. [default: constant; mlp with --hidden and --structure "
            "general, where a learned G(x) can redirect an input as a tank's overflow does (docs/hidden.md)]",
            show_default=False,
        ),
    ] = None,
    structure: Annotated[
        ChosenStructure | None,
        typer.Option(
            help="J: canonical ([[0,I],[-I,0]] for (q..., p...)), interleaved ((q1,p1,q2,p2,...)), or general "
            "(J(x) = S(x) - S(x)^T learned, R on all coordinates, any state dimension: tanks, thermal and "
            "chemical parts, docs/general.md). [default: canonical]",
        ),
    ] = None,
    structure_file: Annotated[
        Path | None, typer.Option(help="A skew-symmetric J (.npy) instead of --structure.")
    ] = None,
    dissipation_on: Annotated[
        str | None,
        typer.Option(
            help="Coordinates R acts on: momenta (the p of each (q, p) pair), all (the paper's choice), or 0-based "
            "state indices like 1,3 or the data file's coordinate names like omega1,omega2; R's other rows and "
            "columns are zero. Default: momenta; all with --structure-file or --structure general.",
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
        HamiltonianKind | None,
        typer.Option(
            help="H: general (one MLP of x) or separable (V(q) + T(p), two MLPs; with --structure-file: first half "
            "of the state, second half).",
        ),
    ] = None,
    input_on: Annotated[
        str | None,
        typer.Option(
            help="Coordinates G's inputs act on: all, momenta, or state indices like 1,3 or the data file's "
            "coordinate names. [default: all]"
        ),
    ] = None,
    periodic: Annotated[
        str | None,
        typer.Option(
            help="State coordinates that are angles (0-based indices like 0 or 0,2, or the data file's coordinate "
            "names like theta1,theta2): the networks see their cos and sin, so the learned H, R and G are "
            "2 pi-periodic in them. [default: none]"
        ),
    ] = None,
    velocities: Annotated[
        bool,
        typer.Option(
            "--velocities",
            help="The second coordinate of each (q, v) pair is a measured velocity, not a momentum: learn a "
            "mass M > 0 (--mass) and use J = [[0, M^-1], [-M^-1, 0]] (docs/velocities.md).",
        ),
    ] = False,
    mass: Annotated[
        MassKind | None,
        typer.Option(
            help="With --velocities, the mass in p = M v: diagonal (one constant per pair), constant (a full SPD "
            "M) or configuration (M(q) = L(q) L(q)^T + eps I from a network of the positions: linkages, "
            "docs/linkages.md). [default: diagonal]",
            show_default=False,
        ),
    ] = None,
    input_map: Annotated[
        str | None,
        typer.Option(
            help="With --velocities, a known input map: identity (input j is a force on velocity j's joint) or "
            "the velocity each input drives (0-based state indices or the data file's names, like 3 for an "
            "acrobot's elbow); G is then M^-1 there, not learned, and fixes the energy's scale. [default: "
            "learned G]",
            show_default=False,
        ),
    ] = None,
    friction: Annotated[
        FrictionKind | None,
        typer.Option(
            help="With --velocities, a term of R on each joint's momentum besides the learned R: coulomb (a smooth "
            "Coulomb friction torque mu v / sqrt(v^2 + delta^2) per joint, mu >= 0 learned (fitted by "
            "the linear start), delta 5% of the velocity's scale; docs/linkages.md) or none. [default: none; coulomb with --structure-of a "
            "two-link kind whose mu1 or mu2 > 0]",
            show_default=False,
        ),
    ] = None,
    potential_harmonics: Annotated[
        bool | None,
        typer.Option(
            "--potential-harmonics/--no-potential-harmonics",
            help="With --mass configuration and every position --periodic: V(q) has a term on the angles' first "
            "harmonics and their products of two, bounded, where the linkage start puts its fitted V exactly "
            "(docs/linkages.md); --no-potential-harmonics: V is the network and the quadratic part alone. "
            "[default: on exactly there]",
            show_default=False,
        ),
    ] = None,
    mass_features: Annotated[
        int | None,
        typer.Option(
            help="With --mass configuration: M(q)'s network is one hidden layer of this many features of the "
            "positions, whose last layer the linkage start fits by least squares (docs/linkages.md); 0: an MLP "
            "like the others (--width, --depth). [default: 128 with --mass configuration]",
            show_default=False,
        ),
    ] = None,
    quadratic: Annotated[
        bool,
        typer.Option(
            "--quadratic/--no-quadratic",
            help="H has a quadratic part (z - c)^T Q (z - c) / 2 (Q PSD), started at the data's best linear "
            "port-Hamiltonian model by Levenberg-Marquardt (docs/quadratic.md); --no-quadratic: H is "
            "the network alone, as phctl trained it before.",
        ),
    ] = True,
    hidden: Annotated[
        int | None,
        typer.Option(
            help="Hidden coordinates: the model's state is the data's measured coordinates followed by N that no "
            "sensor records; each simulation window's hidden start is estimated from its first --hidden-samples "
            "samples (needs --horizon K >= those samples; docs/hidden.md). [default: 0]",
            show_default=False,
        ),
    ] = None,
    hidden_samples: Annotated[
        int | None,
        typer.Option(
            help="With --hidden: how many measured samples (and the inputs between them) estimate a hidden start, "
            "in training windows and in phctl rollout. [default: 16]",
            show_default=False,
        ),
    ] = None,
    overflow: Annotated[
        str | None,
        typer.Option(
            help="A store that overflows at a top (a tank): its coordinate (a 0-based state index, a hidden one "
            "counting after the measured, or the data file's name). A sharp learned gate cuts the inputs' flow "
            "into it above a learned level and routes the cut flow to the other coordinates by learned shares "
            '(docs/general.md, "Overflow"). [default: none]',
            show_default=False,
        ),
    ] = None,
    structure_of: Annotated[
        str | None,
        typer.Option(
            help="Train a part of this kind (KIND:PARAMS, see 'phctl kinds'): its J, and the R and H forms that "
            "make its energy identifiable, instead of --structure, --dissipation-on, --dissipation-diagonal, "
            "--hamiltonian and --input-on.",
            show_default=False,
        ),
    ] = None,
    within: Annotated[
        Path | None,
        typer.Option(
            help="Learn one part inside an assembly: a system file of named parts (compose --spec's) in which "
            "every other part is known or a stored model and every gain is given; --data is the whole "
            "assembly's trajectories (docs/within.md).",
            show_default=False,
        ),
    ] = None,
    part: Annotated[
        str | None, typer.Option(help="With --within: the name of the part to learn.", show_default=False)
    ] = None,
    checkpoint_every: Annotated[int, typer.Option(help="Save a checkpoint in the store every N steps (0: never).")] = 0,
    resume: Annotated[
        bool, typer.Option("--resume", help="Continue from this run's checkpoint, if there is one.")
    ] = False,
    name: NameOption = None,
    store: StoreOption = None,
    quiet: QuietOption = False,
    x64: X64Option = False,
    seeds: Annotated[
        str | None,
        typer.Option(
            help="Train an ensemble in one program, one model per seed: '0-9' or '1,4,7'. "
            "Each model equals its --seed run bit for bit; --name NAME names them NAME-SEED."
        ),
    ] = None,
    restarts: Annotated[
        int,
        typer.Option(
            help="Train N seeds (--seed and the N - 1 after it) in one program and store only the one whose model "
            "has the lowest validation error (needs --val-fraction); each is its --seed run bit for bit. For "
            "hidden coordinates, whose fits vary most with the seed (docs/hidden.md).",
        ),
    ] = 1,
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
    """Train a port-Hamiltonian neural network; the last stdout line is its hash (with --seeds, one line per
    member, then the ensemble's)."""
    from .. import workflows
    from ..io.hdf5 import prefetch_trajectories
    from ..training import TrainOptions

    prefetch_trajectories(data)  # read while JAX imports
    form = ModelForm(  # None (a flag left out): PHNNConfig's default, or --structure-of's form
        width=width,
        depth=depth,
        activation=activation,
        dissipation=dissipation,
        input=input_matrix,
        structure=structure,
        dissipation_on=dissipation_on,
        dissipation_diagonal=dissipation_diagonal or None,
        hamiltonian=hamiltonian,
        input_on=input_on,
        periodic=periodic,
        velocities=velocities or None,
        mass=mass,
        input_map=input_map,
        friction=friction,
        potential_harmonics=potential_harmonics,
        mass_features=mass_features,
        quadratic=quadratic,
        hidden=None if hidden == 0 else hidden,
        hidden_samples=hidden_samples,
        overflow=overflow,
    )
    options = TrainOptions(
        steps=steps,
        batch_size=batch_size,
        learning_rate=lr,
        seed=seed,
        schedule=schedule,
        horizon=parse_horizon(horizon),
        keep=keep,
        patience=patience,
        refine=refine,
        bootstrap=bootstrap,
    )
    execution = workflows.Execution(
        seeds=parse_seeds(seeds) if seeds is not None else None,
        vectorize=vectorize,
        devices=devices,
        distributed=distributed,
        eval_every=eval_every,
        checkpoint_every=checkpoint_every,
        resume=resume,
        restarts=restarts,
    )
    if within is not None or part is not None:
        _check_within(within, part, test, structure_file)
        assert within is not None  # _check_within refuses --within or --part alone
        assert part is not None
        result = workflows.train_within(
            data,
            within=within,
            part=part,
            form=form,
            options=options,
            execution=execution,
            structure_of=structure_of,
            name=name,
            store=store,
            x64=x64,
            val_fraction=val_fraction,
            units=units,
            report=ConsoleReporter(quiet),
        )
    else:
        with native_stdout_to_stderr() if distributed else contextlib.nullcontext():
            result = workflows.train(
                data,
                test=test,
                form=form,
                options=options,
                execution=execution,
                structure_file=structure_file,
                structure_of=structure_of,
                name=name,
                store=store,
                x64=x64,
                val_fraction=val_fraction,
                units=units,
                report=ConsoleReporter(quiet),
            )
    for model in result.models:  # none on the processes of a multi-host run other than process 0
        emit(model.hash)
    if result.ensemble_hash is not None:
        emit(result.ensemble_hash)


def _check_within(within: Path | None, part: str | None, test: Path | None, structure_file: Path | None) -> None:
    """--within and --part go together, without the flags a part learned inside does not take."""
    from ..errors import UsageError

    if within is None or part is None:
        missing = "--part NAME" if within is not None else "--within SYSTEM.toml"
        raise UsageError(f"--within and --part go together; give {missing}", param=("within", "part"))
    for given, flag in ((test, "--test"), (structure_file, "--structure-file")):
        if given is not None:
            raise UsageError(f"--within does not take {flag}", param="within")

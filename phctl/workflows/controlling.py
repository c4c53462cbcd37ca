"""Control a true plant through a learned model (or, as the baseline, through the plant itself)."""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Sequence

import numpy as np

from .._runtime.numbers import check_number
from .._runtime.precision import compute_dtype
from ..data import Trajectories
from ..errors import InvalidInputError, NumericalError, UsageError
from ..io.hdf5 import write_trajectories
from ..io.models import load_models, object_header
from ..io.paths import refuse_overwriting_inputs
from ..io.store import StorePath, open_store
from ..report import QUIET, Reporter
from ..systems import describe_system
from ._control_options import Controller, Run
from ._naming import coordinate_index, model_label
from .common import CouplingLike, check_output_path, models_precision
from .simulation import true_system


@dataclasses.dataclass(frozen=True)
class ControlResult:
    model: str | None  # the model's hash (None with oracle)
    metrics: dict
    states: np.ndarray  # [N, T+1, n], the plant's
    inputs: np.ndarray  # [N, T, m]
    dt: float
    coordinates: list[str]


def parse_target(items: Sequence[str], coordinates: list[str], x64: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """(target, weights) from ``COORD=VALUE`` items: COORD a coordinate's name, its 0-based index,
    or ``*`` for every coordinate. Coordinates no item names are free (weight 0). A coordinate
    named twice (by name or index, or beside ``*``) is a usage error, and so is a value that is
    not finite in the compute dtype (float32, float64 under ``x64``)."""
    n = len(coordinates)
    target, weights = np.zeros(n), np.zeros(n)
    if not items:
        raise UsageError("give a target: COORD=VALUE (a coordinate's name or index, or *=VALUE)", param="target")
    set_by: dict[int, str] = {}
    for item in items:
        name, sep, value = item.partition("=")
        try:
            number = float(value) if sep else None
        except ValueError:
            number = None
        if number is None:
            raise UsageError(f"target {item!r} is not COORD=VALUE with VALUE a number", param="target")
        check_number(number, f"target {item!r}: the value", x64, param="target")
        name = name.strip()
        if name == "*":
            chosen = list(range(n))
        elif (index := coordinate_index(name, coordinates)) is not None and 0 <= index < n:
            chosen = [index]
        else:
            raise UsageError(
                f"target {item!r} names no coordinate; the plant's are {', '.join(coordinates)} (or 0..{n - 1}, or *)",
                param="target",
            )
        again = [i for i in chosen if i in set_by]
        if again:
            raise UsageError(
                f"target {item!r} sets {coordinates[again[0]]} again (after {set_by[again[0]]!r}); "
                "give each coordinate once",
                param="target",
            )
        set_by.update(dict.fromkeys(chosen, item))
        target[chosen], weights[chosen] = number, 1.0
    return target, weights


def parse_drive(items: Sequence[str], inputs: list[str]) -> np.ndarray | None:
    """The 0/1 mask of the inputs named by ``items`` (names or 0-based indices); None for all.
    An input named twice (by name or index) is a usage error."""
    if not items:
        return None
    active = np.zeros(len(inputs))
    for item in items:
        i = coordinate_index(item, inputs)
        if i is None or not 0 <= i < len(inputs):
            raise UsageError(
                f"drive {item!r} names no input; the plant's are {', '.join(inputs) or 'none'} (or their indices)",
                param="drive",
            )
        if active[i]:
            raise UsageError(f"drive {item!r} names {inputs[i]} again; give each input once", param="drive")
        active[i] = 1.0
    return active


def control(
    ref: str | None,
    *,
    spec: str | os.PathLike | None = None,
    subsystems: list[str] | None = None,
    coupling: CouplingLike = None,
    oracle: bool = False,
    target: Sequence[str] = (),
    drive: Sequence[str] = (),
    input_weight: float = 1e-3,
    u_max: float | None = None,
    controller: Controller = Controller(),
    run: Run = Run(),
    out: str | os.PathLike | None = None,
    plot: str | os.PathLike | None = None,
    store: StorePath = None,
    x64: bool = False,
    report: Reporter = QUIET,
) -> ControlResult:
    """Drive a plant toward a target with inputs computed from a model; report the closed loop.

    Arguments:
        ref: the model (submodel, composite or ensemble), or None with ``oracle``.
        spec, subsystems, coupling: the plant, as ``simulate`` takes it; it is simulated in
            float64 by RK4 in the loop, the inputs held over each sample.
        oracle: plan through the plant itself (the baseline every figure is judged against).
        target: ``COORD=VALUE`` items (see :func:`parse_target`).
        drive: the inputs the controller may use, by name (``motor.voltage``) or 0-based index;
            the others are held at zero. Empty: all of them.
        input_weight: r, the cost of |u|^2 per sample.
        u_max: the bound |u_i| <= u_max, met exactly.
        controller: MPC or damping injection, and their settings.
        run: steps, sample period, initial states and the tolerance band.
        out: write the closed-loop trajectories (HDF5, as ``simulate`` writes them).
        plot: draw the states and inputs of trajectory 0 (.png, .pdf, .svg).

    Returns:
        A :class:`ControlResult`.
    """
    from ..control import Objective

    outputs = {"out": out, "plot": plot}
    refuse_overwriting_inputs(outputs, {"spec": spec, "coupling": coupling})
    _check_request(ref, oracle, out, plot, input_weight, u_max)
    plant, systems, named, inputs = true_system(subsystems, coupling, spec, outputs=outputs)
    coordinates = list(named) if named is not None else [f"x[{i}]" for i in range(plant.state_dim)]
    goal, weights = parse_target(target, coordinates, x64)
    active = parse_drive(drive, list(inputs) if inputs is not None else [f"u[{i}]" for i in range(plant.control_dim)])
    x0 = _initial_states(run, plant.state_dim)
    objective = Objective(goal, weights, float(input_weight), u_max, active)
    st = open_store(store)
    digest = None if oracle else st.resolve(ref or "")
    with models_precision(x64, st, [] if digest is None else [digest], report) as wide:
        model = _model(st, digest, plant, wide)
        dt = run.dt if run.dt is not None else _model_dt(st, digest)
        loop = _run(model, plant, objective, controller, x0, run.steps, dt)
    if not np.all(np.isfinite(loop.states)):
        raise NumericalError("the closed loop reached NaN or inf: the controller destabilised the plant")
    metrics = _metrics(loop, objective, plant, dt, run.tolerance, controller)
    metrics["targets"] = {coordinates[i]: float(goal[i]) for i in np.flatnonzero(weights)}
    if out is not None:
        write_trajectories(
            out,
            Trajectories(loop.states, loop.inputs, dt),
            system=describe_system(plant),
            subsystem_state_dims=[s.state_dim for s in systems],
            seed=run.seed if run.x0 is None else None,
            coordinates=named,
        )
    if plot is not None:
        from ..io.plot import plot_closed_loop

        plot_closed_loop(
            plot,
            loop.states[0],
            loop.inputs[0],
            dt,
            goal,
            weights,
            coordinates,
            inputs_named=None if inputs is None else list(inputs),
            title=f"{controller.kind} through "
            + ("the plant itself (oracle)" if digest is None else f"model {model_label(st, digest, ref)}")
            + ", trajectory 0",
        )
    who = "the plant itself (oracle)" if digest is None else f"model {digest[:12]}"
    report.note(
        f"{controller.kind} through {who}: "
        f"cost {metrics['cost']:.4g}, final error {metrics['final_error']:.3g}, "
        f"{metrics['step_seconds'] * 1e3:.2f} ms per step"
    )
    return ControlResult(digest, metrics, loop.states, loop.inputs, dt, coordinates)


def _check_request(ref, oracle: bool, out, plot, input_weight: float, u_max) -> None:
    if oracle == (ref is not None):
        raise UsageError("give a model REF, or oracle (the plant as its own model), not both", param=("ref", "oracle"))
    check_output_path(out)
    if plot is not None:
        from ..io.plot import PLOT_SUFFIXES, pyplot

        check_output_path(plot, PLOT_SUFFIXES)
        pyplot()
    if not (input_weight >= 0 and np.isfinite(input_weight)):
        raise UsageError(f"input_weight must be a finite number >= 0, got {input_weight}", param="input_weight")
    if u_max is not None and not (u_max > 0 and np.isfinite(u_max)):
        raise UsageError(f"u_max must be a finite number > 0, got {u_max}", param="u_max")


def _initial_states(run: Run, n: int) -> np.ndarray:
    if run.x0 is None:
        return np.random.default_rng(run.seed).uniform(-run.x0_range, run.x0_range, (run.trajectories, n))
    if len(run.x0) != n:
        raise UsageError(f"x0 has {len(run.x0)} values but the plant has {n} coordinates", param="x0")
    return np.asarray(run.x0, np.float64)[None]


def _model(st, digest: str | None, plant, wide: bool):
    """The model to plan through, in the compute dtype: the stored one, or the plant (oracle)."""
    from ..simulation import cast_floats

    if digest is None:
        return cast_floats(plant, compute_dtype(wide))
    (_,), (model,) = load_models(st, [digest])
    if (model.state_dim, model.control_dim) != (plant.state_dim, plant.control_dim):
        raise InvalidInputError(
            f"model {digest[:12]} has {model.state_dim} state dimension(s) and {model.control_dim} input(s), "
            f"but the plant has {plant.state_dim} and {plant.control_dim}"
        )
    if model.control_dim == 0:
        raise InvalidInputError(f"model {digest[:12]} takes no inputs: there is nothing to control with")
    return model


def _model_dt(st, digest: str | None) -> float:
    """The sample period a model was trained at (its first learned submodel's), else 0.01 s."""
    while digest is not None:
        header = object_header(st, digest)
        kind = header.kind
        if kind == "phnn":
            return float(header.provenance.get("dt", 0.01))
        if kind == "ensemble":
            digest = header.members[0]
        elif kind == "composite":
            learned = [h for h in header.submodels if object_header(st, h).kind == "phnn"]
            digest = learned[0] if learned else None
        else:
            break
    return 0.01


def _run(model, plant, objective, controller: Controller, x0, steps: int, dt: float):
    from ..control import closed_loop, damping_controller, mpc_controller

    if controller.kind == "mpc":
        policy = mpc_controller(
            model, objective, dt, controller.horizon, controller.iterations, plant.control_dim, controller.optimiser
        )
    else:
        policy = damping_controller(model, controller.gain, objective, plant.control_dim)
    return closed_loop(plant, policy, x0, steps, dt)


def _metrics(loop, objective, plant, dt: float, tolerance: float, controller: Controller) -> dict:
    from ..control import energies

    targeted = objective.weights > 0
    error = (loop.states - objective.target)[..., targeted]
    final = np.linalg.norm(error[:, -1], axis=-1)
    inside = np.all(np.abs(error) <= tolerance, axis=-1)  # [N, T+1]
    violations = 0 if objective.u_max is None else int(np.sum(np.abs(loop.inputs) > objective.u_max * (1 + 1e-9)))
    energy = energies(plant, loop.states)
    return {
        "controller": controller.kind,
        "cost": float(np.mean([objective.cost(s[None], u[None]) for s, u in zip(loop.states, loop.inputs)])),
        "final_error": float(final.mean()),
        "time_in_band": float(inside[:, 1:].sum(axis=1).mean() * dt),
        "settled_at": _settled_at(inside, dt),
        "bound_violations": violations,
        "max_abs_input": float(np.max(np.abs(loop.inputs))),
        "step_seconds": float(np.median(loop.step_seconds[1:]))
        if len(loop.step_seconds) > 1
        else float(loop.step_seconds[0]),
        "first_step_seconds": float(loop.step_seconds[0]),
        "plant_energy_start": float(energy[:, 0].mean()),
        "plant_energy_end": float(energy[:, -1].mean()),
        "trajectories": int(loop.states.shape[0]),
        "steps": int(loop.inputs.shape[1]),
        "dt": dt,
    }


def _settled_at(inside: np.ndarray, dt: float) -> float | None:
    """The time from which every trajectory stays in the band to the end; None if one ends outside."""
    if not inside[:, -1].all():
        return None
    last_outside = [np.flatnonzero(~row) for row in inside]
    return float(max((o[-1] + 1 if len(o) else 0) for o in last_outside) * dt)

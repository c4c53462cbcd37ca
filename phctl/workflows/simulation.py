"""Simulate a true (composite) system and write its trajectories; write the chain coupling."""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from .._runtime.numbers import check_whole
from .._runtime.precision import compute_dtype, precision
from ..errors import InvalidInputError, NumericalError, UsageError
from ..io.couplings import load_coupling, save_coupling
from ..io.hdf5 import write_trajectories
from ..io.paths import refuse_overwriting_inputs
from ..io.systemfile import MAX_SUBSYSTEMS, expand_repeats, is_parts_file, read_parts_file
from ..report import QUIET, Reporter
from ..simulation import simulate_system, sine_controls
from ..systems import AbstractPart, Composite, check_coupling, describe_system, parse_subsystem
from ..systems import chain_coupling as make_chain
from .common import CouplingLike, check_output_path, resolve_system

# The most simulate holds of the arrays it writes (float64 states, the clean ones too with noise,
# and controls): 2 GiB. Computing them takes about twice as much at its peak (0.48 GB of them, 50
# trajectories of 2,000 steps of a 200-part chain, peaked at 1.05 GB). The default
# 100 trajectories of 500 steps of a 1,000-part chain take 1.2 GB.
MAX_SIMULATED_BYTES = 2 * 2**30


@dataclasses.dataclass(frozen=True)
class Excitation:
    """Initial states and inputs of the simulated trajectories.

    Attributes:
        trajectories: N, the number of trajectories.
        steps: T, the steps per trajectory.
        dt: the time step in seconds.
        control: "none", or "sine": u = A sin(w t + phi), A~U(0,1), w~U(0.5,3), phi~U(0,2pi).
        control_on: the subsystems whose inputs are driven, numbered from 1 as phctl's
            messages count them (None: all).
        x0_range: initial states uniform in [-r, r]^n.
        seed: seed of the initial states and control parameters.
        noise: the standard deviation of Gaussian measurement noise added to the written
            states (not to the dynamics); the clean states are kept as ``states_clean``.
    """

    trajectories: int = 100
    steps: int = 500
    dt: float = 0.01
    control: str = "none"
    control_on: tuple[int, ...] | None = None
    x0_range: float = 1.0
    seed: int = 0
    noise: float = 0.0

    def __post_init__(self):
        for field in ("trajectories", "steps"):
            if getattr(self, field) < 1:
                raise UsageError(f"{field} must be >= 1, got {getattr(self, field)}", param=field)
        if not (self.dt > 0 and self.dt < float("inf")):
            raise UsageError(f"dt must be a finite number > 0, got {self.dt}", param="dt")
        if not (self.x0_range >= 0 and self.x0_range < float("inf")):
            raise UsageError(f"x0_range must be a finite number >= 0, got {self.x0_range}", param="x0_range")
        if not (self.noise >= 0 and self.noise < float("inf")):
            raise UsageError(f"noise must be a finite number >= 0, got {self.noise}", param="noise")
        if self.control not in ("none", "sine"):
            raise UsageError(f"control must be 'none' or 'sine', got {self.control!r}", param="control")
        check_whole(self.seed, "seed", seed=True, param="seed")
        self.check_size(None, 0)  # refused before any system is read, whatever its size

    def check_size(self, state_dim: int | None, control_dim: int) -> None:
        """Refuse trajectories x steps of a system of this size (None: of one coordinate, the least)
        whose arrays would pass MAX_SIMULATED_BYTES (a UsageError: the options are what to change)."""
        copies = 2 if self.noise > 0 else 1  # the noisy states and the clean ones
        size = 8 * self.trajectories * ((self.steps + 1) * (state_dim or 1) * copies + self.steps * control_dim)
        if size > MAX_SIMULATED_BYTES:
            of, least = ("", "at least ") if state_dim is None else (f" of a {state_dim}-dimensional system", "")
            raise UsageError(
                f"trajectories x steps = {self.trajectories:,} x {self.steps:,}{of} take {least}{size / 2**30:.3g} GiB; "
                f"simulate writes at most {MAX_SIMULATED_BYTES // 2**30} GiB (float64 states and controls): "
                "fewer trajectories or steps, or several files",
                param=("trajectories", "steps"),
            )


@dataclasses.dataclass(frozen=True)
class SimulateResult:
    path: Path
    trajectories: int
    steps: int
    state_dim: int


def simulate(
    out: str | os.PathLike,
    subsystems: list[str] | None = None,
    coupling: CouplingLike = None,
    *,
    spec: str | os.PathLike | None = None,
    excitation: Excitation = Excitation(),
    velocities: bool = False,
    x64: bool = False,
    report: Reporter = QUIET,
) -> SimulateResult:
    """Simulate the system of ``subsystems`` joined by ``coupling`` with RK4 in float64; write ``out``.

    Arguments:
        out: the HDF5 file to write.
        subsystems: specs like ``spring-mass-damper:m=1,k=1.2,b=1.7`` (``N*SPEC``: N copies).
        coupling: C (array, SparseCoupling or .npy / .npz path); needed for several subsystems.
        spec: a system file (TOML) giving the subsystems and C instead, or named parts wired by
            name (every gain a number), whose coordinate names the file then records.
        excitation: initial states and inputs (see :class:`Excitation`).
        velocities: write each part's momenta as the velocities a sensor measures, v = p / m
            (:meth:`phctl.systems.AbstractPart.masses`), before any noise is added, and
            record which coordinates they are (attribute ``velocities``); for
            ``phctl train --velocities``. Every part with momenta must have masses.
        x64: the system's numbers (parameters, gains, C) need only be finite in float64, and C is
            held in float64; without it they must be finite in float32, as the models that learn
            it compute, and C is held in float32 (the simulation runs in float64 either way).
    """
    outputs = {"OUT.h5": out}
    refuse_overwriting_inputs(outputs, {"spec": spec, "coupling": coupling})
    system, systems, coordinates, _ = true_system(
        subsystems, coupling, spec, lambda: check_output_path(out), outputs=outputs, x64=x64
    )
    on = _control_on(excitation.control_on, len(systems))
    e = excitation
    e.check_size(system.state_dim, system.control_dim)
    rng = np.random.default_rng(e.seed)
    x0 = rng.uniform(-e.x0_range, e.x0_range, (e.trajectories, system.state_dim))
    cdims = [s.control_dim for s in systems]
    if e.control == "sine":
        offsets = np.concatenate([[0], np.cumsum(cdims)]).astype(int)
        channels = [c for i in on for c in range(offsets[i], offsets[i + 1])]
        u = sine_controls(rng, e.trajectories, e.steps, e.dt, sum(cdims), channels)
    else:
        u = np.zeros((e.trajectories, e.steps, sum(cdims)))
    converted: list[int] | None = None
    if velocities:  # checked before simulating
        coordinates, converted = _velocity_names(systems, coordinates)
    data = simulate_system(system, x0, u, e.dt)
    if velocities:
        clean = None if data.states_clean is None else _to_velocities(systems, data.states_clean)
        data = dataclasses.replace(data, states=_to_velocities(systems, data.states), states_clean=clean)
    if e.noise > 0:  # its own stream: the same seed gives the same clean states with or without noise
        noise_rng = np.random.default_rng(np.random.SeedSequence([e.seed, 0x6E6F697365]))
        noisy = data.states + noise_rng.normal(0.0, e.noise, data.states.shape)
        data = dataclasses.replace(data, states=noisy, states_clean=data.states)
    _check_finite(data.states)
    write_trajectories(
        out,
        data,
        system=describe_system(system),
        subsystem_state_dims=[s.state_dim for s in systems],
        seed=e.seed,
        coordinates=coordinates,
        measurement={
            **({"noise_std": e.noise} if e.noise > 0 else {}),
            **({"velocities": converted} if converted is not None else {}),
        },
    )
    report.note(
        f"wrote {out}: {e.trajectories} trajectories x {e.steps} steps of a {system.state_dim}-dimensional system"
    )
    return SimulateResult(Path(out), e.trajectories, e.steps, system.state_dim)


def _check_finite(states: np.ndarray) -> None:
    """Refuse states that reached inf or NaN (an unstable system, or one too stiff for dt)."""
    finite = np.isfinite(states).all(axis=2)
    if not finite.all():
        i, t = (int(v[0]) for v in np.nonzero(~finite))
        raise NumericalError(
            f"the simulated states reach inf or NaN (trajectory {i + 1}, step {t}): the system is unstable "
            "at this dt, or its parameters, gains or initial states are too large; nothing was written"
        )


def _to_velocities(systems, states: np.ndarray) -> np.ndarray:
    """``states`` [..., n] with every part's momenta as velocities (:meth:`AbstractPart.to_velocities`)."""
    out, offset = np.array(states, dtype=np.float64, copy=True), 0
    for part in systems:
        if isinstance(part, AbstractPart) and part.velocity_coordinates:
            out[..., offset : offset + part.state_dim] = part.to_velocities(out[..., offset : offset + part.state_dim])
        offset += part.state_dim
    return out


def _velocity_names(systems, coordinates) -> tuple[list[str] | None, list[int]]:
    """(the coordinates' names with the velocities' names; the indices of the velocities)."""
    names, converted, offset = list(coordinates or []), [], 0
    for k, part in enumerate(systems):
        velocity = part.velocity_coordinates if isinstance(part, AbstractPart) else {}
        if not velocity and (part.state_dim > 1 or not isinstance(part, AbstractPart)):
            kind = getattr(part, "kind", type(part).__name__)
            raise InvalidInputError(
                f"--velocities: subsystem {k + 1} ({kind}) has no masses to turn its momenta into velocities",
                param="velocities",
            )
        for i in velocity:
            converted.append(offset + i)
            if names:
                names[offset + i] = names[offset + i].rsplit(".", 1)[0] + "." + part.velocity_coordinates[i][0]
        offset += part.state_dim
    return names or None, converted


def true_system(
    subsystems: list[str] | None,
    coupling: CouplingLike,
    spec,
    check=lambda: None,
    *,
    outputs: Mapping[str, str | os.PathLike | None] | None = None,
    x64: bool = False,
):
    """(the system, its subsystems, its coordinates' and inputs' names or None) from specs and C,
    or a system file.

    ``check`` runs once the description is read and before the system is built (the caller's
    output checks, so that a bad description is reported first). ``outputs`` (label -> path)
    are refused where one is the coupling file a system file names, before that file is read.
    Every number of the system must be finite in float32, or in float64 under ``x64``, which also
    holds C in float64."""
    if spec is not None and (subsystems or coupling is not None):
        raise UsageError("give spec, or subsystems and coupling, not both", param=("spec", "coupling"))
    if spec is not None and is_parts_file(Path(spec)):  # named parts wired by name
        wiring = read_parts_file(Path(spec), x64=x64).wiring
        if wiring.unknown:
            raise InvalidInputError(
                f'{spec}: connection {wiring.unknown[0].label} has gain = "fit"; simulate needs every gain '
                "(write the true one in the file you simulate)"
            )
        check()
        systems = list(wiring.parts)
        with precision(x64):
            system = Composite(systems, wiring.coupling()) if len(systems) > 1 else systems[0]
        return system, systems, wiring.coordinates, wiring.inputs
    subsystems, coupling = resolve_system(spec, subsystems, coupling, "spec")
    if spec is not None and outputs:
        refuse_overwriting_inputs(outputs, {"coupling file the system file names": coupling})
    specs = expand_repeats(subsystems, None if spec is None else Path(spec))
    if len(specs) > 1 and coupling is None:
        error = UsageError if spec is None else InvalidInputError  # the command line's, or the system file's
        raise error(f"{len(specs)} subsystems need coupling C.npy (see 'phctl chain-coupling')", param="coupling")
    check()
    systems = _parse_all(specs, spec, x64)
    if len(systems) == 1 and coupling is None:
        return systems[0], systems, None, None
    C = load_coupling(coupling, x64=x64) if isinstance(coupling, (str, os.PathLike)) else coupling
    check_coupling(C, tuple(s.state_dim for s in systems))
    with precision(x64):
        return Composite(systems, C), systems, None, None


def _parse_all(specs: list[str], spec, x64: bool) -> list:
    """The parts of the specs (each distinct spec parsed once), in the compute dtype; a spec's
    problem names the system file it is written in."""
    parsed: dict[str, AbstractPart] = {}
    for s in dict.fromkeys(specs):
        try:
            parsed[s] = parse_subsystem(s, dtype=compute_dtype(x64))
        except InvalidInputError as e:
            raise InvalidInputError(f"{spec}: {e}" if spec is not None else str(e), param=e.params) from None
    return [parsed[s] for s in specs]


def _control_on(indices: tuple[int, ...] | None, k: int) -> list[int]:
    if indices is None:
        return list(range(k))
    bad = [i for i in indices if not 1 <= i <= k]
    if bad:
        raise UsageError(f"control_on index {bad[0]} is out of range: there are {k} subsystem(s)", param="control_on")
    return sorted({i - 1 for i in indices})


def write_chain_coupling(k: int, out: str | os.PathLike, *, report: Reporter = QUIET) -> None:
    """Write the paper's chain C for k (dq, p) subsystems: .npy dense, .npz sparse."""
    if k < 1:
        raise UsageError(f"a chain needs K >= 1 subsystems, got {k}")
    if k > MAX_SUBSYSTEMS:
        raise UsageError(f"a chain of K = {k:,} subsystems: a system has at most {MAX_SUBSYSTEMS:,}")
    dense = 8 * (2 * k) ** 2
    if Path(out).suffix == ".npy" and dense > MAX_SIMULATED_BYTES:
        raise UsageError(
            f"a dense chain of K = {k:,} subsystems takes {dense / 2**30:.3g} GiB; write it sparse, as .npz "
            f"(a .npy is at most {MAX_SIMULATED_BYTES // 2**30} GiB)"
        )
    check_output_path(out, (".npy", ".npz"))
    save_coupling(out, make_chain(k, sparse=Path(out).suffix == ".npz"))
    report.note(f"wrote {out}: {2 * k}x{2 * k} chain coupling of {k} subsystems")

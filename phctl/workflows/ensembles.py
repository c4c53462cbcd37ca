"""Ensembles in the store: write them, calibrate their band on a part's held-out data."""

from __future__ import annotations

import dataclasses
import hashlib
import os

import numpy as np

from .._runtime.memory import DEFAULT_MAX_MEMORY, chunk_size, format_bytes, parse_bytes
from .._runtime.numbers import check_whole
from .._runtime.precision import as_compute_dtype
from ..data import Trajectories, check_range
from ..errors import InvalidInputError, NumericalError, UsageError
from ..io.hdf5 import read_trajectories
from ..io.models import ObjectHeader, encode_ensemble, load_models, object_header
from ..io.store import Store, StorePath, open_store
from ..report import QUIET, Reporter
from .common import check_data_matches, check_new_name, models_precision, refuse_mask
from .rollouts import check_hidden_records, hidden_calibration_on

LEVEL = 0.9  # phctl.ensemble.LEVEL, here without importing JAX


def object_hash(blob: bytes) -> str:
    return hashlib.sha256(blob).hexdigest()


def calibration_on(ensemble, data: Trajectories, x64: bool) -> dict:
    """The band's calibration (:func:`phctl.ensemble.fit_calibration`) on ``data``, recorded with its hash."""
    from ..ensemble import fit_calibration

    states, controls = as_compute_dtype(data.states, data.controls_or_zeros(ensemble.control_dim), x64=x64)
    steps = data.dt if data.uniform else data.step_sizes()
    mask = data.transition_mask() if data.ragged else None
    fitted = fit_calibration(ensemble, states, controls, steps, mask)
    return {**fitted, "data_sha256": data.content_hash()}


SAMPLED_STATES = 256  # how many of a part's training states its ensemble records for estimate


def state_statistics(data: Trajectories) -> dict:
    """What ``estimate`` draws states from: each coordinate's mean and standard deviation over
    the data's samples (padding left out), a fixed draw of SAMPLED_STATES of the samples
    themselves, and the time step."""
    valid = np.arange(data.states.shape[1])[None, :] < data.valid_lengths()[:, None]
    samples = data.states[valid]
    rng = np.random.default_rng(np.random.SeedSequence([len(samples), 0x657374]))
    drawn = samples[rng.choice(len(samples), min(SAMPLED_STATES, len(samples)), replace=False)]
    return {
        "states": {
            "mean": samples.mean(0).tolist(),
            "std": samples.std(0).tolist(),
            "sample": np.round(drawn, 12).tolist(),
        },
        "dt": float(data.dt),
    }


@dataclasses.dataclass(frozen=True)
class Resolution:
    """A command's model refs, each resolved once: its hash and its object's header, by ref."""

    hashes: dict[str, str]
    headers: dict[str, ObjectHeader]

    @classmethod
    def of(cls, st: Store, refs) -> Resolution:
        """Each distinct ref of ``refs`` (None, a known part, is left out), in order of first mention."""
        hashes = {r: st.resolve(r) for r in dict.fromkeys(refs) if r is not None}
        return cls(hashes, {r: object_header(st, h) for r, h in hashes.items()})

    def is_ensemble(self, ref: str | None) -> bool:
        return ref is not None and self.headers[ref].kind == "ensemble"


def part_ensembles(resolution: Resolution, refs: list[str | None]) -> list[str | None]:
    """Per subsystem, the hash of the ensemble its model comes from (None: a single model or known part)."""
    return [resolution.hashes[r] if r is not None and resolution.is_ensemble(r) else None for r in refs]


def calibration_line(calibration: dict, source: str) -> str:
    return (
        f"calibrated the 90% band on {source}: coverage {calibration['coverage_before']:.2f} "
        f"before, {calibration['coverage_after']:.2f} after (half-width x "
        f"{min(calibration['scales']):.3g} .. {max(calibration['scales']):.3g} per coordinate)"
    )


@dataclasses.dataclass(frozen=True)
class CalibrateResult:
    hash: str  # the calibrated ensemble
    members: list[str]
    calibration: dict


def calibrate(
    ref: str,
    data: str | os.PathLike,
    *,
    name: str | None = None,
    store: StorePath = None,
    x64: bool = False,
    report: Reporter = QUIET,
) -> CalibrateResult:
    """Calibrate an ensemble of submodels' 90% band on held-out data of their part; store it.

    Arguments:
        ref: an ensemble of submodels (``train --seeds``), by name, hash or prefix.
        data: held-out trajectories of the part the members were trained on (never a
            composite's: a composite takes its parts' calibrations).
        name: name the calibrated ensemble; by default ``ref``'s name moves to it when
            ``ref`` is a name.

    Returns:
        A :class:`CalibrateResult`.
    """
    check_new_name(name)
    traj = read_trajectories(data)
    refuse_mask(traj, data, "calibrate")
    st = open_store(store)
    digest = st.resolve(ref)
    header = object_header(st, digest)
    if header.kind != "ensemble":
        raise InvalidInputError(f"{ref!r} is a {header.kind}, not an ensemble; train one with --seeds")
    if any(object_header(st, m).kind != "phnn" for m in header.members):
        raise InvalidInputError(
            f"{ref!r} is an ensemble of composites: calibrate its parts' ensembles on their own held-out data "
            "and compose again (a composite takes its parts' calibrations)"
        )
    with models_precision(x64, st, [digest], report) as wide:
        (_,), (ensemble,) = load_models(st, [digest])
        check_data_matches(ensemble, traj, data, hidden_ok=True)
        check_range(traj, data, wide)
        if ensemble.hidden:  # each record simulated whole by every member, from its own estimated start
            check_hidden_records(ensemble.stacked.config, traj, data)
            calibration = hidden_calibration_on(ensemble, traj, wide)
        else:
            calibration = calibration_on(ensemble, traj, wide)
    report.note(calibration_line(calibration, str(data)))
    target = name if name is not None else (ref if st.refs().get(ref) == digest else None)
    blob = encode_ensemble(header.members, header.provenance, calibration)
    with st.lock():
        missing = [m for m in header.members if not st.path_of(m).exists()]
        if missing:
            raise InvalidInputError(f"member {missing[0][:12]} was removed while this command ran (by gc?); rerun it")
        new = st.put(blob)
        if target:
            st.set_ref(target, new)
    return CalibrateResult(new, list(header.members), calibration)


def member_refs(st: Store, resolution: Resolution, refs: list[str]) -> list[list[str]] | None:
    """Per member i, ``refs`` with each ensemble replaced by its member i; None if no ref is an ensemble.

    The pairing: member i of a composite is built from member i of every ensemble among its
    parts, and a single model (or known part) is shared by every member. Ensembles of
    different sizes are refused.
    """
    ensembles = {r: list(resolution.headers[r].members) for r in dict.fromkeys(refs) if resolution.is_ensemble(r)}
    if not ensembles:
        return None
    sizes = {len(m) for m in ensembles.values()}
    if len(sizes) > 1:
        given = ", ".join(f"{r} has {len(m)}" for r, m in ensembles.items())
        raise InvalidInputError(
            f"ensembles of different sizes ({given}): member i of the composite is built from member i of "
            "each ensemble, so they must have as many members"
        )
    for r, members in ensembles.items():
        if object_header(st, members[0]).kind == "composite":
            raise InvalidInputError(f"{r!r} is an ensemble of composites; compose the parts' ensembles instead")
    return [[ensembles[r][i] if r in ensembles else resolution.hashes[r] for r in refs] for i in range(sizes.pop())]


def coupled_parts(couplings, dims: list[int]) -> list[set[int]]:
    """Per part, the parts that any of ``couplings`` (dense matrices or SparseCouplings, one per
    member) joins to it: a non-zero entry in block (i, j) of C."""
    bounds = np.cumsum([0, *dims])
    linked: list[set[int]] = [set() for _ in dims]
    for C in couplings:
        if hasattr(C, "rows"):
            keep = np.asarray(C.vals) != 0
            rows, cols = np.asarray(C.rows)[keep], np.asarray(C.cols)[keep]
        else:
            rows, cols = np.nonzero(np.asarray(C))
        for i, j in zip(np.searchsorted(bounds, rows, "right") - 1, np.searchsorted(bounds, cols, "right") - 1):
            if i != j:
                linked[int(i)].add(int(j))
    return linked


def parts_calibration(
    resolution: Resolution, refs: list[str | None], dims: list[int], couplings=()
) -> tuple[dict | None, list[str]]:
    """A composite ensemble's calibration from its parts': their per-coordinate factors.

    The coupling carries each part's errors, and its members' disagreement, into the parts it is
    joined to, so a learned part's coordinate takes at least the largest factor of any learned
    part that ``couplings`` join to it (on the systems of benchmarks/ensembles.py, a Duffing part
    joined to a cosh part covered 0.60 of its true states with its own factors, 0.93 with this).
    A single model or known part (ref None) has no held-out rollouts of its own, and its members
    agree until the coupling carries the learned parts' disagreement into it, so its coordinates
    take the geometric mean of the learned parts' factors. Returns (calibration, the ensembles
    that have none)."""
    per: list[list[float] | None] = []
    uncalibrated = []
    for r in refs:
        header = None if r is None else resolution.headers[r]
        if header is None or header.kind != "ensemble":
            per.append(None)
        elif header.calibration is not None:
            per.append([float(v) for v in header.calibration["scales"]])
        else:
            per.append(None)
            uncalibrated.append(r)
    if uncalibrated:
        return None, list(dict.fromkeys(uncalibrated))
    learned = [v for factors in per if factors is not None for v in factors]
    shared = float(np.exp(np.mean(np.log(learned)))) if learned else 1.0
    linked = coupled_parts(couplings, dims)
    scales = []
    for i, (factors, n) in enumerate(zip(per, dims)):
        if factors is None:
            scales += [shared] * n
            continue
        widest = max((max(f) for j in linked[i] if (f := per[j]) is not None), default=0.0)
        scales += [max(v, widest) for v in factors]
    return {"level": LEVEL, "scales": scales, "from": "parts", "widened_by": "coupled parts"}, []


def ensemble_note(report: Reporter, members: int, calibration: dict | None, uncalibrated: list[str]) -> None:
    line = f"an ensemble of {members} composites (member i from member i of each part's ensemble)"
    if calibration is not None:
        line += "; its 90% band carries the parts' calibrations"
    elif uncalibrated:
        line += f"; uncalibrated: {', '.join(uncalibrated)} (phctl calibrate, on its part's held-out data)"
    report.note(line)


def with_models(description, member: list[str]):
    """``description`` with its learned parts' models replaced, in order, by ``member``'s hashes."""
    models = iter(member)
    entries = [e if e.known else dataclasses.replace(e, model=next(models)) for e in description.entries]
    return dataclasses.replace(description, entries=entries)


@dataclasses.dataclass(frozen=True)
class EstimateResult:
    hash: str
    one_step_error: float  # expected, of the ensemble mean, on states like the parts' data
    rollout_error: float  # expected mean error over ``steps`` steps
    steps: int
    spread: float  # the members' mean standard deviation over the rollouts
    states: int  # how many initial states were drawn


def estimate(
    ref: str,
    *,
    steps: int = 500,
    count: int = 256,
    seed: int = 0,
    max_memory: int | str = DEFAULT_MAX_MEMORY,
    store: StorePath = None,
    x64: bool = False,
    report: Reporter = QUIET,
) -> EstimateResult:
    """The expected one-step and rollout errors of a composite ensemble, from its parts alone.

    Initial states are drawn from each part's training data (per coordinate, its mean and
    standard deviation, recorded by ``train --seeds``), every member predicts from them with
    zero inputs, and the members' disagreement, scaled coordinate by coordinate by the ratio of
    error to disagreement each part showed on its own held-out data, estimates the error of the
    mean (:func:`phctl.ensemble.estimate_errors`). docs/ensembles.md says what this assumes.

    Arguments:
        ref: an ensemble of composites (``compose`` or ``fit-coupling`` of part ensembles).
        steps: the rollout horizon, in the parts' time steps.
        count: how many initial states to draw; ``seed`` seeds the draw.
        max_memory: the most the members' predictions in flight may hold, in bytes (or text
            like "2G", "512M"): the states are predicted in chunks that fit
            (:func:`phctl.ensemble.estimate_bytes` each); below one state's, a UsageError that
            says the least.
    """
    max_bytes = parse_bytes(max_memory)
    from ..ensemble import estimate_bytes, estimate_errors

    for value, field in ((steps, "steps"), (count, "count")):
        if value < 1:
            raise UsageError(f"{field} must be >= 1, got {value}", param=field)
    check_whole(seed, "seed", seed=True, param="seed")
    st = open_store(store)
    digest = st.resolve(ref)
    header = object_header(st, digest)
    kind = header.kind
    if kind != "ensemble" or object_header(st, header.members[0]).kind != "composite":
        what = "an ensemble of submodels" if kind == "ensemble" else f"a {kind}"
        raise InvalidInputError(
            f"{ref!r} is {what}: estimate needs a composite ensemble (compose or fit-coupling of ensembles, "
            "train --seeds)"
        )
    parts = header.provenance.get("part_ensembles")
    if parts is None:
        raise InvalidInputError(
            f"{ref!r} does not record its parts' ensembles (composed by an older phctl); compose it again"
        )
    with models_precision(x64, st, [digest], report) as wide:
        (_,), (ensemble,) = load_models(st, [digest])
        x0, dt, one_step_ratio, rollout_ratio = _draw_from_parts(
            st, parts, list(ensemble.stacked.state_dims), count, seed
        )
        n, itemsize = x0.shape[1], (8 if wide else 4)
        chunk = chunk_size(
            count,
            estimate_bytes(ensemble.size, steps, n, itemsize),
            max_bytes,
            unit="initial state",
            detail=f"{ensemble.size} members x {steps + 1:,} states x {n:,} coordinates",
        )
        if chunk < count:
            report.note(
                f"the members predict {-(-count // chunk)} chunks of {chunk} initial states, one after another, to "
                f"hold at most {format_bytes(max_bytes)} of predictions at once (max_memory)"
            )
        figures = estimate_errors(ensemble, x0, dt, steps, one_step_ratio, rollout_ratio, chunk=chunk)
    if not figures["finite"]:
        raise NumericalError("the members' predictions reach NaN or inf from states like the parts' data")
    return EstimateResult(digest, figures["one_step_error"], figures["rollout_error"], steps, figures["spread"], count)


def _draw_from_parts(st: Store, parts: list[str | None], dims: list[int], count: int, seed: int):
    """(initial states [count, n], dt, one-step ratio, rollout ratio per coordinate) from the parts'
    ensembles: each part's states drawn from the training states its ensemble recorded, the
    parts independently; a known part or single model starts at 0, with ratio 1."""
    rng = np.random.default_rng(seed)
    blocks, one, roll, dts = [], [], [], []
    for digest, n in zip(parts, dims, strict=True):
        if digest is None:
            blocks.append(np.zeros((count, n)))
            one += [1.0] * n
            roll += [1.0] * n
            continue
        header = object_header(st, digest)
        recorded, calibration = header.provenance, header.calibration or {}
        hidden = object_header(st, header.members[0]).raw.get("config", {}).get("hidden", 0)
        if hidden:
            raise InvalidInputError(
                f"part ensemble {digest[:12]} has {hidden} hidden coordinate(s): estimate draws whole states from "
                "its data, which do not hold them"
            )
        if "sample" not in recorded.get("states", {}) or "one_step_ratio" not in calibration:
            raise InvalidInputError(
                f"part ensemble {digest[:12]} has no record of its data or no calibration with error ratios: "
                "train it with --seeds and held-out data (--test or --val-fraction), or run phctl calibrate"
            )
        sample = np.asarray(recorded["states"]["sample"], np.float64)
        blocks.append(sample[rng.integers(0, len(sample), count)])
        one += calibration["one_step_ratio"]
        roll += calibration["rollout_ratio"]
        dts.append(recorded["dt"])
    if not dts:
        raise InvalidInputError("no part of this composite is an ensemble: there is no disagreement to estimate from")
    return np.concatenate(blocks, axis=1), float(min(dts)), np.asarray(one), np.asarray(roll)

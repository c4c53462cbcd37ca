"""Bring measurements into phctl: a long-format CSV to an HDF5 trajectory file (schema version 2)."""

from __future__ import annotations

import dataclasses
import os

import numpy as np

from ..data import clip_mask
from ..errors import UsageError
from ..io.csvfile import read_long_csv
from ..io.hdf5 import write_trajectories
from ..io.paths import refuse_overwriting_inputs
from ..report import QUIET, Reporter
from .common import check_output_path


@dataclasses.dataclass(frozen=True)
class ImportResult:
    trajectories: int
    samples: int  # states in all trajectories
    state_dim: int
    control_dim: int
    ragged: bool
    masked: int = 0  # samples (state values) marked as clipped


def import_csv(
    source: str | os.PathLike,
    out: str | os.PathLike,
    *,
    time: str,
    states: list[str],
    controls: list[str] | None = None,
    trajectory: str | None = None,
    clip_above: float | dict[str, float] | None = None,
    clip_below: float | dict[str, float] | None = None,
    report: Reporter = QUIET,
) -> ImportResult:
    """Read ``source`` (one row per sample) and write its trajectories to ``out``.

    Arguments:
        time: the column of sample times (strictly increasing within a trajectory).
        states: the state columns, in the order of the model's state.
        controls: the input columns (sample k's act until sample k+1).
        trajectory: the column telling trajectories apart (None: one trajectory).
        clip_above: mark the state samples at or above this value as clipped (a number: every
            state column; {column: value}: those columns), in the file's ``mask``, which
            training and rollout metrics leave out (docs/FORMATS.md, "Masked samples").
        clip_below: likewise, at or below.

    Returns:
        An :class:`ImportResult`; the file has each trajectory's ``time`` and, when they
        differ in length, ``lengths``.
    """
    refuse_overwriting_inputs({"OUT.h5": out}, {"IN.csv": source})
    above = _clip_columns(clip_above, states, "clip_above")
    below = _clip_columns(clip_below, states, "clip_below")
    check_output_path(out)
    data = read_long_csv(source, time=time, states=states, controls=controls, trajectory=trajectory)
    if above or below:
        data = clip_mask(data, above, below)
    write_trajectories(out, data, coordinates=list(states))
    lengths = data.valid_lengths()
    masked = 0 if data.mask is None else int(data.mask.sum())
    result = ImportResult(
        data.num_trajectories, int(lengths.sum()), data.state_dim, data.control_dim, data.ragged, masked
    )
    report.note(
        f"wrote {out}: {result.trajectories} trajectories of {lengths.min()} to {lengths.max()} samples "
        f"({result.state_dim} states, {result.control_dim} controls), mean step {data.dt:.4g} s"
    )
    if above or below:
        report.note(_clipped_line(data, states, above, below))
    return result


def _clip_columns(values: float | dict[str, float] | None, states: list[str], param: str) -> dict[int, float]:
    """{state index: value} of a clip option: one value for every state column, or by name."""
    if values is None:
        return {}
    if not isinstance(values, dict):
        return {j: float(values) for j in range(len(states))}
    unknown = [name for name in values if name not in states]
    if unknown:
        raise UsageError(
            f"{param} names {unknown[0]!r}, which is not a state column (states: {', '.join(states)})", param=param
        )
    return {states.index(name): float(value) for name, value in values.items()}


def _clipped_line(data, states: list[str], above: dict[int, float], below: dict[int, float]) -> str:
    """One line: how many samples of each clipped column were marked."""
    counts = np.zeros(len(states), np.int64) if data.mask is None else data.mask.sum(axis=(0, 1))
    marked = [f"{states[j]} {int(counts[j])}" for j in sorted({*above, *below})]
    total = int(counts.sum())
    if total == 0:
        return "no sample reached a clip value: nothing is masked, and the file has no 'mask'"
    return f"masked {total} clipped sample(s) ({', '.join(marked)}); training and rollout metrics leave them out"

"""Bring measurements into phctl: a long-format CSV to an HDF5 trajectory file (schema version 2)."""

from __future__ import annotations

import dataclasses
import os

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


def import_csv(
    source: str | os.PathLike,
    out: str | os.PathLike,
    *,
    time: str,
    states: list[str],
    controls: list[str] | None = None,
    trajectory: str | None = None,
    report: Reporter = QUIET,
) -> ImportResult:
    """Read ``source`` (one row per sample) and write its trajectories to ``out``.

    Arguments:
        time: the column of sample times (strictly increasing within a trajectory).
        states: the state columns, in the order of the model's state.
        controls: the input columns (sample k's act until sample k+1).
        trajectory: the column telling trajectories apart (None: one trajectory).

    Returns:
        An :class:`ImportResult`; the file has each trajectory's ``time`` and, when they
        differ in length, ``lengths``.
    """
    refuse_overwriting_inputs({"OUT.h5": out}, {"IN.csv": source})
    check_output_path(out)
    data = read_long_csv(source, time=time, states=states, controls=controls, trajectory=trajectory)
    write_trajectories(out, data, coordinates=list(states))
    lengths = data.valid_lengths()
    result = ImportResult(data.num_trajectories, int(lengths.sum()), data.state_dim, data.control_dim, data.ragged)
    report.note(
        f"wrote {out}: {result.trajectories} trajectories of {lengths.min()} to {lengths.max()} samples "
        f"({result.state_dim} states, {result.control_dim} controls), mean step {data.dt:.4g} s"
    )
    return result

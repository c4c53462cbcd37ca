"""Runs of samples at a coordinate's extreme: what a sensor that clips leaves in a recording.

A level sensor that saturates at 10 V records 10.0 for as long as the level stays above
its range. Nothing in such a run tells it from a plant that really rests there, so phctl
does not mask it by itself; ``phctl train`` warns where a file without a ``mask`` has one
(docs/FORMATS.md, "Masked samples"), naming the coordinate, the value and the flag that
marks it.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from ._trajectories import Trajectories

PLATEAU_SAMPLES = 10
"""The shortest run of equal samples at a coordinate's maximum or minimum that is reported."""


@dataclasses.dataclass(frozen=True)
class Plateau:
    """The longest run of samples at one coordinate's extreme over the whole file."""

    coordinate: int
    side: str  # "above": at its maximum, "below": at its minimum
    value: float
    samples: int  # the longest run, in consecutive samples of one trajectory
    trajectory: int  # where that run is


def plateaus(data: Trajectories, min_run: int = PLATEAU_SAMPLES) -> list[Plateau]:
    """Every coordinate that sits at exactly its maximum (or minimum) over the data for at
    least ``min_run`` consecutive samples of one trajectory (the padding left out); a
    coordinate that never varies is left out (a state nothing drives, not a clipped one)."""
    lengths = data.valid_lengths()
    valid = np.arange(data.states.shape[1])[None, :] < lengths[:, None]
    found = []
    for j in range(data.state_dim):
        x = data.states[..., j]
        live = x[valid]
        high, low = float(live.max()), float(live.min())
        if high == low:
            continue
        for side, value in (("above", high), ("below", low)):
            runs = [(_longest_run((x[i] == value) & valid[i]), i) for i in range(data.num_trajectories)]
            samples, trajectory = max(runs)
            if samples >= min_run:
                found.append(Plateau(j, side, value, samples, trajectory))
    return found


def _longest_run(hit: np.ndarray) -> int:
    """The longest run of True in ``hit``."""
    if not hit.any():
        return 0
    edges = np.diff(np.concatenate([[0], hit.astype(np.int8), [0]]))
    return int(np.max(np.flatnonzero(edges == -1) - np.flatnonzero(edges == 1)))


def clip_mask(data: Trajectories, above: dict[int, float], below: dict[int, float]) -> Trajectories:
    """``data`` with the samples of coordinate j at or above ``above[j]`` (at or below
    ``below[j]``) masked, beside any mask it has; the padding is never masked."""
    valid = np.arange(data.states.shape[1])[None, :] < data.valid_lengths()[:, None]
    mask = np.zeros(data.states.shape, bool) if data.mask is None else data.mask.copy()
    for j, value in above.items():
        mask[..., j] |= (data.states[..., j] >= value) & valid
    for j, value in below.items():
        mask[..., j] |= (data.states[..., j] <= value) & valid
    return dataclasses.replace(data, mask=mask if mask.any() else None)

"""Drawing transitions and windows from trajectories (for the coupling fits)."""

from __future__ import annotations

import numpy as np

from ..errors import UsageError
from ._trajectories import window_starts


def sample_transitions(states: np.ndarray, controls: np.ndarray, count: int, seed: int):
    """``count`` transitions drawn uniformly without replacement from all trajectories."""
    N, T1, n = states.shape
    total = N * (T1 - 1)
    if count < 1:
        raise UsageError(f"transitions must be >= 1, got {count}", param="transitions")
    if count > total:
        raise UsageError(f"transitions {count} exceeds the {total} transitions in the data", param="transitions")
    idx = np.random.default_rng(seed).choice(total, size=count, replace=False)
    i, t = np.divmod(idx, T1 - 1)
    return states[i, t], controls[i, t], states[i, t + 1]


def sample_windows(states, controls, steps, lengths, count: int, horizon: int, seed: int):
    """``count`` windows of ``horizon`` transitions drawn uniformly without replacement from
    every valid start: (x0 [W, n], u [W, K, m], xs [W, K, n], dts [W, K]).

    ``steps`` [N, T] holds each transition's time step and ``lengths`` [N] each
    trajectory's valid states (None: all); windows never reach into the padding.
    """
    N, T1, _ = states.shape
    if count < 1:
        raise UsageError(f"transitions must be >= 1, got {count}", param="transitions")
    starts = window_starts(np.full(N, T1) if lengths is None else lengths, horizon)
    if count > len(starts):
        raise UsageError(
            f"transitions {count} exceeds the {len(starts)} windows of {horizon} steps in the data", param="transitions"
        )
    i, t = starts[np.random.default_rng(seed).choice(len(starts), size=count, replace=False)].T
    k = t[:, None] + np.arange(horizon)[None, :]
    return states[i, t], controls[i[:, None], k], states[i[:, None], k + 1], steps[i[:, None], k]


def window_transitions(x0, u, xs, dts):
    """Every transition inside the windows, flattened: (x, u, x', dt), dt of shape [W K, 1]."""
    W, K, n = xs.shape
    x = np.concatenate([np.asarray(x0)[:, None], np.asarray(xs)[:, :-1]], axis=1)
    return (
        x.reshape(W * K, n),
        np.asarray(u).reshape(W * K, -1),
        np.asarray(xs).reshape(W * K, n),
        np.asarray(dts).reshape(W * K, 1),
    )

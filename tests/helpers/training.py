"""Short training problems: data, configurations and validation functions that test modules and
their fresh processes (tests/scripts/sharded_runs.py, windows_on_two_devices.py) share."""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from phctl.models import PHNNConfig
from phctl.training import FitResult, TrainOptions, Windows, make_windows

# Single transitions of a forced damped oscillator (transitions()): ensembles and sharding.
TRANSITIONS_CONFIG = PHNNConfig(2, 1, width=16)
TRANSITIONS_OPTIONS = TrainOptions(steps=120, batch_size=16)

# Unforced K-step windows (rough_windows()): multi-step training, validation and curricula.
WINDOWS_CONFIG = PHNNConfig(state_dim=2, control_dim=0, width=8, depth=1)


def transitions(n: int = 400, seed: int = 0, noise: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(x, u, x_next): transitions of a damped oscillator (dt = 0.01), enough for a short run."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(-1, 1, (n, 2)).astype(np.float32)
    u = rng.uniform(-1, 1, (n, 1)).astype(np.float32)
    f = np.stack([x[:, 1], -x[:, 0] - 0.5 * x[:, 1] + u[:, 0]], axis=1)
    return x, u, (x + 0.01 * f + noise * rng.normal(size=x.shape)).astype(np.float32)


def rough_windows(horizon: int, seed: int = 0) -> Windows:
    """Windows of ``horizon`` steps (dt = 0.05) over six random-walk trajectories of 41 states
    and no input: rough, but deterministic."""
    rng = np.random.default_rng(seed)
    states = np.cumsum(rng.normal(scale=0.05, size=(6, 41, 2)), axis=1).astype(np.float32)
    return make_windows(states, np.zeros((6, 40, 0), np.float32), np.full((6, 40), 0.05, np.float32), None, horizon)


def scripted(values: Sequence[float]) -> tuple[Callable[[object], float], list[object]]:
    """A validation function that returns ``values`` in turn (and records the calls)."""
    calls: list[object] = []

    def validate(model: object) -> float:
        calls.append(model)
        return values[len(calls) - 1]

    return validate, calls


def selection(result: FitResult) -> dict:
    """Which model training with validation kept (``result.selection``: None without validation)."""
    assert result.selection is not None, "trained without validation"
    return result.selection

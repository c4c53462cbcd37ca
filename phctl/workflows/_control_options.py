"""The options of ``control`` (JAX-free, so that the command line reads its choices without JAX)."""

from __future__ import annotations

import dataclasses
from typing import Literal

import numpy as np

from .._runtime.numbers import check_numbers, check_whole
from ..errors import UsageError

ControllerKind = Literal["mpc", "damping"]
Optimiser = Literal["adam", "lbfgs"]


@dataclasses.dataclass(frozen=True)
class Controller:
    """How inputs are chosen.

    Attributes:
        kind: "mpc" (receding horizon through the model's RK4 rollout) or "damping"
            (u = -gain y, y = G^T grad H of the model).
        horizon: MPC's planning horizon, in samples.
        iterations: optimiser iterations per sample (warm-started from the last plan).
        optimiser: "adam" or "lbfgs" (optax's).
        gain: damping injection's K.
    """

    kind: ControllerKind = "mpc"
    horizon: int = 30
    iterations: int = 20
    optimiser: Optimiser = "adam"
    gain: float = 1.0

    def __post_init__(self):
        if self.kind not in ("mpc", "damping"):
            raise UsageError(f"controller must be 'mpc' or 'damping', got {self.kind!r}", param="controller")
        if self.optimiser not in ("adam", "lbfgs"):
            raise UsageError(f"optimiser must be 'adam' or 'lbfgs', got {self.optimiser!r}", param="optimiser")
        for field in ("horizon", "iterations"):
            if getattr(self, field) < 1:
                raise UsageError(f"{field} must be >= 1, got {getattr(self, field)}", param=field)
        if not (self.gain >= 0 and np.isfinite(self.gain)):
            raise UsageError(f"gain must be a finite number >= 0, got {self.gain}", param="gain")


@dataclasses.dataclass(frozen=True)
class Run:
    """The closed loop's length, initial states and what counts as reaching the target.

    Attributes:
        steps: samples to run.
        dt: the sample period, seconds (None: the model's training data's, else 0.01).
        x0: one initial state (n values), or None to draw ``trajectories`` uniformly in
            [-x0_range, x0_range]^n with ``seed``, as ``phctl simulate`` draws them.
        tolerance: the band around the target (on every targeted coordinate) for
            ``time_in_band``.
    """

    steps: int = 500
    dt: float | None = None
    x0: tuple[float, ...] | None = None
    trajectories: int = 1
    x0_range: float = 1.0
    seed: int = 0
    tolerance: float = 0.02

    def __post_init__(self):
        for field in ("steps", "trajectories"):
            if getattr(self, field) < 1:
                raise UsageError(f"{field} must be >= 1, got {getattr(self, field)}", param=field)
        if self.dt is not None and not (self.dt > 0 and np.isfinite(self.dt)):
            raise UsageError(f"dt must be a finite number > 0, got {self.dt}", param="dt")
        if self.x0 is not None:
            check_numbers(self.x0, "x0", x64=True, param="x0")
        if not (self.x0_range >= 0 and np.isfinite(self.x0_range)):
            raise UsageError(f"x0_range must be a finite number >= 0, got {self.x0_range}", param="x0_range")
        check_whole(self.seed, "seed", seed=True, param="seed")
        if not (self.tolerance > 0 and np.isfinite(self.tolerance)):
            raise UsageError(f"tolerance must be a finite number > 0, got {self.tolerance}", param="tolerance")

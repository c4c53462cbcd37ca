"""Trajectory data in memory: the arrays of the HDF5 interchange contract.

states [N, T+1, n], controls [N, T, m] (None for an unforced system with no
inputs), dt > 0; for simulated measurements, the noise-free states_clean [N, T+1, n]
beside the noisy states (what only evaluation reads). Files are read and written in
``phctl.io.hdf5``.
"""

from __future__ import annotations

import dataclasses
import hashlib

import numpy as np


@dataclasses.dataclass(frozen=True)
class Trajectories:
    states: np.ndarray
    controls: np.ndarray | None
    dt: float
    meta: dict = dataclasses.field(default_factory=dict)
    states_clean: np.ndarray | None = None  # the truth behind noisy states, when it is known

    def against_clean(self) -> Trajectories:
        """The same trajectories with the clean states in place of the measured ones."""
        if self.states_clean is None:
            from .errors import InvalidInputError

            raise InvalidInputError(
                "these data hold no clean states (states_clean); they were not simulated with noise"
            )
        return dataclasses.replace(self, states=self.states_clean, states_clean=None)

    @property
    def num_trajectories(self) -> int:
        return self.states.shape[0]

    @property
    def num_steps(self) -> int:
        return self.states.shape[1] - 1

    @property
    def state_dim(self) -> int:
        return self.states.shape[2]

    @property
    def control_dim(self) -> int:
        return 0 if self.controls is None else self.controls.shape[2]

    def controls_or_zeros(self, m: int | None = None) -> np.ndarray:
        """Controls, or zeros of width m (default: the data's own) where the data have none."""
        if self.controls is not None:
            return self.controls
        m = self.control_dim if m is None else m
        return np.zeros((self.num_trajectories, self.num_steps, m), self.states.dtype)

    def transitions(self, m: int | None = None):
        """(x_t, u_t, x_{t+1}) flattened over trajectories and time."""
        n = self.state_dim
        u = self.controls_or_zeros(m)
        return (
            self.states[:, :-1].reshape(-1, n),
            u.reshape(self.num_trajectories * self.num_steps, u.shape[-1]),
            self.states[:, 1:].reshape(-1, n),
        )

    def driven_inputs(self) -> np.ndarray:
        """Which control channels are ever non-zero, shape (m,)."""
        if self.controls is None:
            return np.zeros(0, bool)
        return np.any(self.controls != 0, axis=(0, 1))

    def content_hash(self) -> str:
        """sha256 of the arrays and dt alone (not path, time or metadata)."""
        h = hashlib.sha256()
        for name, arr in (("states", self.states), ("controls", self.controls)):
            if arr is None:
                h.update(f"{name}:none;".encode())
                continue
            a = np.ascontiguousarray(arr, dtype="<f8")
            h.update(f"{name}:{a.shape};".encode())
            h.update(a.tobytes())
        h.update(f"dt:{float(self.dt)!r}".encode())
        return h.hexdigest()

"""Trajectory data in memory: the arrays of the HDF5 interchange contract.

states [N, T+1, n], controls [N, T, m] (None for an unforced system with no
inputs), dt > 0; for simulated measurements, the noise-free states_clean [N, T+1, n]
beside the noisy states (what only evaluation reads). Measured data may also carry
their sample times, time [N, T+1] (each row strictly increasing; then every
transition has its own step, and dt is their mean), and lengths [N] (trajectory i
is its first lengths[i] states; the rest is padding, held here at the last valid
state with zero controls, so that it is finite and contributes nothing), and
mask [N, T+1, n] (True where a sample is not to be trusted, a sensor that clipped:
training and the metrics leave it out; None: every sample counts). Files are read
and written in ``phctl.io.hdf5``.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from .._runtime.digest import content_hash


def window_starts(lengths, horizon: int, stride: int = 1) -> np.ndarray:
    """(trajectory, first transition) of every window of ``horizon`` transitions, one
    starting every ``stride`` steps, inside trajectories of ``lengths`` states: [W, 2] int32.

    A trajectory shorter than the horizon is an error: it would hold no window.
    """
    from ..errors import UsageError

    lengths = np.asarray(lengths)
    if horizon > int(lengths.min()) - 1:
        raise UsageError(
            f"horizon {horizon} is longer than the shortest trajectory ({int(lengths.min()) - 1} transitions)",
            param="horizon",
        )
    return np.concatenate(
        [
            np.stack([np.full(len(t), i), t], axis=1)
            for i, n in enumerate(lengths)
            for t in [np.arange(0, n - horizon, stride)]
        ]
    ).astype(np.int32)


def _masking(mask: np.ndarray | None) -> np.ndarray | None:
    """``mask``, or None where it masks nothing: such data train as data without one."""
    return None if mask is None or not np.any(mask) else mask


@dataclasses.dataclass(frozen=True)
class Trajectories:
    states: np.ndarray
    controls: np.ndarray | None
    dt: float
    meta: dict = dataclasses.field(default_factory=dict)
    states_clean: np.ndarray | None = None  # the truth behind noisy states, when it is known
    time: np.ndarray | None = None  # [N, T+1] sample times (None: uniform, t = k dt)
    lengths: np.ndarray | None = None  # [N] valid states per trajectory (None: all T+1)
    mask: np.ndarray | None = None  # [N, T+1, n] bool, True: a masked (clipped) sample (None: none)

    @property
    def uniform(self) -> bool:
        """Every transition is one step of ``dt`` (no recorded sample times)."""
        return self.time is None

    @property
    def ragged(self) -> bool:
        return self.lengths is not None and bool(np.any(self.lengths < self.states.shape[1]))

    def valid_lengths(self) -> np.ndarray:
        """States per trajectory, shape (N,)."""
        if self.lengths is None:
            return np.full(self.num_trajectories, self.states.shape[1], np.int64)
        return np.asarray(self.lengths, np.int64)

    def valid_states(self) -> np.ndarray:
        """Every state that is data rather than padding, shape (K, n)."""
        return self.states[np.arange(self.states.shape[1])[None, :] < self.valid_lengths()[:, None]]

    def transition_mask(self) -> np.ndarray:
        """Which transitions (i, t) are data rather than padding, shape (N, T)."""
        return np.arange(self.num_steps)[None, :] < (self.valid_lengths() - 1)[:, None]

    def step_sizes(self) -> np.ndarray:
        """Each transition's time step, shape (N, T); zero in the padding."""
        if self.time is None:
            steps = np.full((self.num_trajectories, self.num_steps), float(self.dt))
        else:
            steps = np.diff(self.time, axis=1)
        return np.where(self.transition_mask(), steps, 0.0)

    def masked_states(self) -> np.ndarray:
        """Which states (i, t) have a masked coordinate, shape (N, T+1); never the padding."""
        if self.mask is None:
            return np.zeros(self.states.shape[:2], bool)
        valid = np.arange(self.states.shape[1])[None, :] < self.valid_lengths()[:, None]
        return np.any(self.mask, axis=-1) & valid

    def clean_transitions(self) -> np.ndarray:
        """Which transitions (i, t) are data with no masked coordinate at either end, shape (N, T)."""
        masked = self.masked_states()
        return self.transition_mask() & ~masked[:, :-1] & ~masked[:, 1:]

    def sample_times(self) -> np.ndarray:
        """The time of every state, shape (N, T+1): the recorded times, or k dt."""
        if self.time is not None:
            return self.time
        return np.broadcast_to(np.arange(self.states.shape[1]) * float(self.dt), self.states.shape[:2])

    def subset(self, index) -> Trajectories:
        """These trajectories (an index array or slice along N), with everything that belongs to them."""

        def pick(a):
            return None if a is None else a[index]

        return dataclasses.replace(
            self,
            states=self.states[index],
            controls=pick(self.controls),
            states_clean=pick(self.states_clean),
            time=pick(self.time),
            lengths=pick(self.lengths),
            mask=_masking(pick(self.mask)),
        )

    def between(self, first: int, last: int) -> Trajectories:
        """States ``first`` to ``last`` (inclusive) of every trajectory, with their controls and
        times: the transitions first .. last - 1. Whole (not ragged) trajectories only."""
        if self.ragged:
            raise ValueError("between() needs trajectories of one length")

        def states_of(a):
            return None if a is None else a[:, first : last + 1]

        time = states_of(self.time)
        return dataclasses.replace(
            self,
            states=self.states[:, first : last + 1],
            controls=None if self.controls is None else self.controls[:, first:last],
            states_clean=states_of(self.states_clean),
            time=time,
            dt=self.dt if time is None else float(np.mean(np.diff(time, axis=1))),
            lengths=None,
            mask=_masking(states_of(self.mask)),
        )

    def against_clean(self) -> Trajectories:
        """The same trajectories with the clean states in place of the measured ones."""
        if self.states_clean is None:
            from ..errors import InvalidInputError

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
        """(x_t, u_t, x_{t+1}) flattened over trajectories and time (padding left out)."""
        n = self.state_dim
        u = self.controls_or_zeros(m)
        x, u, xn = (
            self.states[:, :-1].reshape(-1, n),
            u.reshape(self.num_trajectories * self.num_steps, u.shape[-1]),
            self.states[:, 1:].reshape(-1, n),
        )
        if self.lengths is None:
            return x, u, xn
        keep = self.transition_mask().reshape(-1)
        return x[keep], u[keep], xn[keep]

    def transition_steps(self) -> np.ndarray:
        """The time step of each of :meth:`transitions`, in the same order."""
        return self.step_sizes()[self.transition_mask()]

    def driven_inputs(self) -> np.ndarray:
        """Which control channels are ever non-zero, shape (m,)."""
        if self.controls is None:
            return np.zeros(0, bool)
        return np.any(self.controls != 0, axis=(0, 1))

    def content_hash(self) -> str:
        """sha256 of the arrays and dt alone (not path, time or metadata)."""
        parts = []
        for name, arr in (("states", self.states), ("controls", self.controls)):
            if arr is None:
                parts.append(f"{name}:none;".encode())
                continue
            a = np.ascontiguousarray(arr, dtype="<f8")
            parts += [f"{name}:{a.shape};".encode(), a.tobytes()]
        parts.append(f"dt:{float(self.dt)!r}".encode())
        # Uneven or ragged data hash their times and lengths too (uniform data hash as before).
        # A mask is hashed too: the same states train to another model with one.
        for name, arr in (("time", self.time), ("lengths", self.lengths), ("mask", self.mask)):
            if arr is not None:
                a = np.ascontiguousarray(arr, dtype="<f8")
                parts += [f"{name}:{a.shape};".encode(), a.tobytes()]
        return content_hash(*parts)

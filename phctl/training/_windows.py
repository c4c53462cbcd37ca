"""Windows of K consecutive transitions (the multi-step loss's data) and curricula of them.

:class:`Windows` hold the trajectories themselves and every start of a window of
``horizon`` transitions: the loss rolls the model out from each window's first state
under the recorded controls and steps, and penalises every predicted state (multiple
shooting, with the measured states as the shooting nodes). A :class:`Curriculum` grows
the horizon in stages.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..data import window_starts
from ._hidden import predict_window
from ._options import LOG_EVERY


class Windows(eqx.Module):
    """Every window of ``horizon`` consecutive transitions of some trajectories.

    The trajectories stay whole (states [N, T+1, n], controls [N, T, m], steps [N, T])
    and a window is its (trajectory, first transition) in ``starts`` [W, 2]; padding
    past a trajectory's length is never part of a window.
    """

    states: jax.Array
    controls: jax.Array
    steps: jax.Array
    starts: jax.Array
    horizon: int = eqx.field(static=True)

    @classmethod
    def of(cls, x0, u, xs, dts) -> Windows:
        """Windows given one by one: x0 [W, n], u [W, K, m], xs [W, K, n], dts [W, K]
        (as ``phctl.data.sample_windows`` draws them), each its own trajectory."""
        x0, u, xs, dts = (jnp.asarray(a) for a in (x0, u, xs, dts))
        W, K = xs.shape[:2]
        return cls(
            states=jnp.concatenate([x0[:, None], xs], axis=1),
            controls=u,
            steps=dts.astype(xs.dtype),
            starts=jnp.stack([jnp.arange(W), jnp.zeros(W, jnp.arange(W).dtype)], axis=1),
            horizon=K,
        )

    @property
    def count(self) -> int:
        return self.starts.shape[0]

    def transitions(self):
        """Windows of one transition as flat transitions: (x [W, n], u [W, m], x' [W, n], dt [W])."""
        if self.horizon != 1:
            raise ValueError(f"transitions() needs windows of one transition, not {self.horizon}")
        x0, u, xs, dts = self.draw(jnp.arange(self.count))
        return x0, u[:, 0], xs[:, 0], dts[:, 0]

    def draw(self, idx):
        """The windows ``idx``: (x0 [B, n], u [B, K, m], xs [B, K, n], dts [B, K])."""
        K = self.horizon

        def one(i, t):
            return (
                self.states[i, t],
                jax.lax.dynamic_slice_in_dim(self.controls[i], t, K),
                jax.lax.dynamic_slice_in_dim(self.states[i], t + 1, K),
                jax.lax.dynamic_slice_in_dim(self.steps[i], t, K),
            )

        return jax.vmap(one)(self.starts[idx, 0], self.starts[idx, 1])


@eqx.filter_jit
def window_error(model, windows: Windows):
    """Mean Euclidean error of the K-step predictions over every window (K = 1: the one-step error)."""

    def one(a):
        x0, u, xs, dts = a
        return jnp.linalg.norm(predict_window(model, x0, u, xs, dts) - xs, axis=-1)

    x0, u, xs, dts = windows.draw(jnp.arange(windows.count))
    chunk = max(1, 65536 // max(1, x0.shape[-1] * windows.horizon))
    return jnp.mean(jax.lax.map(one, (x0, u, xs, dts), batch_size=chunk))


def make_windows(states, controls, steps, lengths, horizon: int, *, stride: int = 1) -> Windows:
    """The windows of ``horizon`` transitions of each trajectory (starting every ``stride`` steps).

    ``lengths`` [N] counts each trajectory's valid states (None: all). A trajectory
    shorter than the horizon is an error: it would hold no window.
    """
    states = np.asarray(states)
    N, T1 = states.shape[:2]
    starts = window_starts(np.full(N, T1) if lengths is None else lengths, horizon, stride)
    placed = jax.device_put((states, np.asarray(controls), np.asarray(steps, states.dtype), starts))
    return Windows(*placed, horizon=horizon)


def horizon_stages(first: int, last: int, steps: int) -> list[tuple[int, int]]:
    """A curriculum's (first step, horizon) stages: the horizon doubles from ``first`` to
    ``last`` (both included), each stage an equal share of the steps."""
    horizons = [first]
    while horizons[-1] * 2 < last:
        horizons.append(horizons[-1] * 2)
    if horizons[-1] != last:
        horizons.append(last)
    # Stages start on multiples of LOG_EVERY where the steps allow, so that every block
    # has the same length and each stage compiles one program.
    quantum = LOG_EVERY if steps >= LOG_EVERY * len(horizons) else 1
    starts = [round(j * steps / len(horizons) / quantum) * quantum for j in range(len(horizons))]
    return [(s, k) for s, k in zip(starts, horizons) if s < steps or s == 0]


@dataclasses.dataclass(frozen=True)
class Curriculum:
    """Stages of training data, each from its first step on: (first step, data), the first at step 0."""

    stages: tuple[tuple[int, Any], ...]

    def at(self, step: int):
        return [data for first, data in self.stages if first <= step][-1]

    def boundaries(self) -> list[int]:
        return [first for first, _ in self.stages[1:]]

"""Windows of K consecutive transitions (the multi-step loss's data) and curricula of them.

:class:`Windows` hold the trajectories themselves and every start of a window of
``horizon`` transitions: the loss rolls the model out from each window's first state
under the recorded controls and steps, and penalises every predicted state (multiple
shooting, with the measured states as the shooting nodes). A :class:`Curriculum` grows
the horizon in stages.

Masked samples (a sensor that clipped: ``Trajectories.mask``) keep the trajectories whole:
no window starts at a state with a masked coordinate, and the masked coordinates of the
states a window predicts weigh nothing in the loss (``Windows.weights``).
"""

from __future__ import annotations

import dataclasses
from typing import Any, Literal

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from ..data import window_starts
from ..integrate import max_step_of
from ._hidden import predict_window
from ._options import LOG_EVERY

Masked = Literal["weigh", "drop"]
"""How :func:`make_windows` treats masked samples: weigh them 0, or drop the windows holding one."""


class Windows(eqx.Module):
    """Every window of ``horizon`` consecutive transitions of some trajectories.

    The trajectories stay whole (states [N, T+1, n], controls [N, T, m], steps [N, T])
    and a window is its (trajectory, first transition) in ``starts`` [W, 2]; padding
    past a trajectory's length is never part of a window. ``weights`` [N, T+1, n] (1: a
    sample that counts, 0: a masked one; None: every one counts) weigh the predicted states'
    coordinates, and then :meth:`draw` returns each window's weights too.
    """

    states: jax.Array
    controls: jax.Array
    steps: jax.Array
    starts: jax.Array
    horizon: int = eqx.field(static=True)
    weights: jax.Array | None = None
    max_step: jax.Array | None = None  # windows that span a gap: :func:`window_error` splits its step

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
        if self.weights is not None:  # flat transitions carry no weights: make_windows(masked="drop")
            raise ValueError("transitions() needs windows without weights")
        x0, u, xs, dts = self.draw(jnp.arange(self.count))[:4]
        return x0, u[:, 0], xs[:, 0], dts[:, 0]

    def draw(self, idx):
        """The windows ``idx``: (x0 [B, n], u [B, K, m], xs [B, K, n], dts [B, K]), and with
        ``weights`` the predicted states' weights ws [B, K, n] after them."""
        K = self.horizon
        weights = self.weights

        def one(i, t):
            window = (
                self.states[i, t],
                jax.lax.dynamic_slice_in_dim(self.controls[i], t, K),
                jax.lax.dynamic_slice_in_dim(self.states[i], t + 1, K),
                jax.lax.dynamic_slice_in_dim(self.steps[i], t, K),
            )
            return window if weights is None else (*window, jax.lax.dynamic_slice_in_dim(weights[i], t + 1, K))

        return jax.vmap(one)(self.starts[idx, 0], self.starts[idx, 1])


@eqx.filter_jit
def window_error(model, windows: Windows):
    """Mean Euclidean error of the K-step predictions over every window (K = 1: the one-step
    error); where the windows span gaps (``windows.max_step``), a gap's step in substeps, as
    ``phctl rollout`` takes it (the loss, differentiated, takes every step whole)."""

    def one(a):
        x0, u, xs, dts = a[:4]
        error = predict_window(model, x0, u, xs, dts, windows.max_step) - xs
        if windows.weights is None:
            return jnp.linalg.norm(error, axis=-1)
        ws = a[4]  # masked coordinates left out; a state with every coordinate masked not counted
        return jnp.linalg.norm(error * ws, axis=-1), jnp.any(ws > 0, axis=-1).astype(error.dtype)

    batch = windows.draw(jnp.arange(windows.count))
    chunk = max(1, 65536 // max(1, batch[0].shape[-1] * windows.horizon))
    if windows.weights is None:
        return jnp.mean(jax.lax.map(one, batch, batch_size=chunk))
    norms, counted = jax.lax.map(one, batch, batch_size=chunk)
    return jnp.sum(norms) / jnp.maximum(jnp.sum(counted), 1)


def make_windows(  # noqa: PLR0913 - the trajectories' arrays, then how windows are cut from them
    states, controls, steps, lengths, horizon: int, *, stride: int = 1, mask=None, masked: Masked = "weigh"
) -> Windows:
    """The windows of ``horizon`` transitions of each trajectory (starting every ``stride`` steps).

    ``lengths`` [N] counts each trajectory's valid states (None: all). A trajectory
    shorter than the horizon is an error: it would hold no window. ``mask`` [N, T+1, n]
    (True: a masked sample) leaves out every window that starts at a state with a masked
    coordinate and, as ``masked`` says, weighs the masked coordinates of the states a window
    predicts 0 ("weigh": the loss's windows) or leaves out every window that holds a masked
    sample ("drop": windows of plain data, without weights). No window spans a gap, a step
    longer than 1.5 times the median (:func:`phctl.integrate.max_step_of`: dropped samples),
    unless every window does (then :func:`window_error` takes a gap in substeps, as ``rollout``
    does): the loss and the starts take each step whole (on the real double
    pendulum ``--horizon 16`` diverged for three seeds of three with windows across its gaps,
    one of three without).
    """
    states = np.asarray(states)
    N, T1 = states.shape[:2]
    starts = window_starts(np.full(N, T1) if lengths is None else lengths, horizon, stride)
    weights = None
    if mask is not None:
        hit = np.any(mask, axis=-1)  # [N, T+1]: a state with a masked coordinate
        if masked == "drop":
            inside = np.cumsum(np.pad(hit, ((0, 0), (1, 0))), axis=1)  # masked states before each index
            free = inside[starts[:, 0], starts[:, 1] + horizon + 1] == inside[starts[:, 0], starts[:, 1]]
        else:
            free = ~hit[starts[:, 0], starts[:, 1]]
            weights = (~np.asarray(mask, bool)).astype(states.dtype)
        starts = starts[free]
    bound = max_step_of(steps) if np.ndim(steps) else None
    spanning = None  # the bound, where windows spanning a gap are kept
    if bound is not None:  # no window spans a gap: RK4 over dropped samples leaves its stability region
        gap = np.cumsum(np.pad(np.asarray(steps) > bound, ((0, 0), (1, 0))), axis=1)  # gaps before each state
        free = gap[starts[:, 0], starts[:, 1] + horizon] == gap[starts[:, 0], starts[:, 1]]
        if free.any():
            starts = starts[free]
        else:  # gaps everywhere (irregular steps, or windows as long as the trajectories): all kept
            spanning = jax.device_put(np.asarray(bound, states.dtype))
    placed = jax.device_put((states, np.asarray(controls), np.asarray(steps, states.dtype), starts))
    weights = None if weights is None else jax.device_put(weights)
    return Windows(*placed, horizon=horizon, weights=weights, max_step=spanning)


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

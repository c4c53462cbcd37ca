"""Ensembles: M models of one structure, predicted together in one program, and their band.

An :class:`Ensemble` stacks its members' array leaves along a new leading axis where they
differ, and keeps once the leaves every member shares (a known part, a composite's
coupling indices), so one ``vmap`` over the members predicts them all.

The band is the members' central 90% interval, per coordinate and time (empirical
quantiles across members). A calibration multiplies its half-width, per coordinate, by
a factor fitted on held-out data of the parts themselves (:func:`calibration_scales`):
raw ensembles are usually over-confident. docs/ensembles.md says what each figure means.

Memory: the members' predictions of N trajectories take M times what one model's do, so
:func:`summarise_members` and :func:`estimate_errors` predict the trajectories ``chunk`` at
a time (one compiled program for every chunk, the last padded with copies of its last
trajectory) and keep of each chunk only what the figures need: the mean, the standard
deviation, the band and each member's error norms per state. :func:`rollout_bytes` and
:func:`estimate_bytes` say what one trajectory of a chunk holds at its peak, from shapes;
``phctl._runtime.memory.chunk_size`` turns a bound (``--max-memory``) into a chunk.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any

import equinox as eqx
import jax
import numpy as np

from ._runtime.host import to_device
from ._runtime.precision import current_dtype
from .errors import InvalidInputError
from .metrics import (
    flat_transitions,
    one_step_predictions,
    one_step_share,
    predict_trajectories,
    rollout_program,
    rollout_share,
    step_limit,
)

LEVEL = 0.9  # the band's nominal coverage

# The most memory one trajectory of a chunk holds at once, per predicted state coordinate of it
# ((T+1) x n of them): PER_MEMBER x the compute dtype's itemsize for each member, and HOST bytes
# of float64 work that does not grow with the members. Upper bounds of what
# benchmarks/memory_bound.py measured (benchmarks/README.md, "Memory bounds": the growth of the
# peak resident set with the chunk, float32, a 100-part chain): rollout 88 bytes at 2 members and
# 118 at 10 (its chunk holds the members' states and one-step predictions on the device, a
# float64 copy of one of them on the host, the band's quantiles and the summary's float64 rows);
# estimate 52 and 184 (the members' rollouts, one-step predictions and deviations from member 0
# on the device; the host keeps norms).
ROLLOUT_PER_MEMBER, ROLLOUT_HOST = 4, 96
ESTIMATE_PER_MEMBER, ESTIMATE_HOST = 5, 48


class Ensemble(eqx.Module):
    """Members of one structure, stacked. Build with :func:`stack_members`.

    ``batched[k]`` says whether array leaf k (in ``jax.tree_util.tree_leaves`` order of
    the arrays) has a member axis; the others are shared by every member.
    """

    stacked: Any
    batched: tuple[bool, ...] = eqx.field(static=True)
    size: int = eqx.field(static=True)

    @property
    def state_dim(self) -> int:
        return self.stacked.state_dim

    @property
    def control_dim(self) -> int:
        return self.stacked.control_dim

    @property
    def hidden(self) -> int:
        """The members' hidden coordinates (0 for parts that have none, composites included)."""
        return getattr(self.stacked, "hidden", 0)

    def _each(self, f):
        """f(member) for every member, stacked on a leading axis (one vmap)."""
        return eqx.filter_vmap(f, in_axes=(self.in_axes(),), axis_size=self.size)(self.stacked)

    def vector_field(self, x, u):
        """The members' mean vector field: how MPC plans through an ensemble."""
        return self._each(lambda m: m.vector_field(x, u)).mean(0)

    def output(self, x):
        """The members' mean passive output y = G^T grad H: what damping injection feeds back."""
        return self._each(lambda m: m.output(x)).mean(0)

    def hamiltonian(self, x):
        """The members' mean energy."""
        return self._each(lambda m: m.hamiltonian(x)).mean(0)

    def in_axes(self):
        """The ``vmap`` axes of ``stacked``: 0 on the member-stacked leaves, None elsewhere."""
        arrays = eqx.filter(self.stacked, eqx.is_array)
        leaves, treedef = jax.tree_util.tree_flatten(arrays)
        return jax.tree_util.tree_unflatten(treedef, [0 if b else None for b in self.batched])

    def member(self, i: int):
        """Member ``i`` as a model of its own (host-side indexing: no program compiled)."""
        if not 0 <= i < self.size:
            raise IndexError(f"member {i} of an ensemble of {self.size}")
        arrays, static = eqx.partition(self.stacked, eqx.is_array)
        leaves, treedef = jax.tree_util.tree_flatten(arrays)
        picked = [jax.device_put(np.asarray(a)[i]) if b else a for a, b in zip(leaves, self.batched)]
        return eqx.combine(jax.tree_util.tree_unflatten(treedef, picked), static)


def stack_members(models: Sequence) -> Ensemble:
    """One :class:`Ensemble` of ``models``, which must share their structure (kind, sizes, config).

    Stacking runs in NumPy: no program is compiled.
    """
    if not models:
        raise InvalidInputError("an ensemble needs at least one member")
    arrays, statics = zip(*(eqx.partition(m, eqx.is_array) for m in models))
    treedef = jax.tree_util.tree_structure(arrays[0])
    rest = jax.tree_util.tree_leaves(statics[0])
    for i, (a, s) in enumerate(zip(arrays, statics)):
        same = jax.tree_util.tree_structure(a) == treedef and jax.tree_util.tree_structure(
            s
        ) == jax.tree_util.tree_structure(statics[0])
        if same:
            same = all(x is y or _equal(x, y) for x, y in zip(jax.tree_util.tree_leaves(s), rest))
        if not same:
            raise InvalidInputError(
                f"ensemble member {i} differs in structure from member 0 (kind, dimensions or architecture); "
                "members must be trained with the same options"
            )
    per_member = [jax.tree_util.tree_leaves(a) for a in arrays]
    if any(
        np.shape(x) != np.shape(y) or np.asarray(x).dtype != np.asarray(y).dtype
        for leaves in per_member[1:]
        for x, y in zip(leaves, per_member[0])
    ):
        raise InvalidInputError("ensemble members differ in the shapes or dtypes of their parameters")
    stacked, batched = [], []
    for column in zip(*per_member):
        host = [np.asarray(c) for c in column]
        if all(np.array_equal(h, host[0]) for h in host[1:]):
            stacked.append(column[0])
            batched.append(False)
        else:
            stacked.append(jax.device_put(np.stack(host)))
            batched.append(True)
    model = eqx.combine(jax.tree_util.tree_unflatten(treedef, stacked), statics[0])
    return Ensemble(model, tuple(batched), len(models))


def _equal(x, y) -> bool:
    try:
        return bool(x == y)
    except (TypeError, ValueError):  # arrays among the static leaves: compare them whole
        return bool(np.array_equal(np.asarray(x), np.asarray(y)))


@eqx.filter_jit
def _members_program(ensemble: Ensemble, states, controls, dt, mask, max_step=None):
    """Every member's rollout from each initial state, one-step predictions and power check
    (``max_step``: :func:`phctl.metrics.rollout_program`'s)."""
    count = states.shape[0]
    x, u, _ = flat_transitions(states, controls)
    step = dt if dt.ndim == 0 else dt.reshape(-1)

    def one(model):
        predicted, on_prediction = rollout_program(model, states, controls, dt, count, mask, max_step)
        return predicted, one_step_predictions(model, x, u, step, max_step), on_prediction["max_power_violation"]

    return eqx.filter_vmap(one, in_axes=(ensemble.in_axes(),), axis_size=ensemble.size)(ensemble.stacked)


@eqx.filter_jit
def _estimate_program(ensemble: Ensemble, x0, controls, dt):
    """The members' disagreement from each of ``x0`` [K, n] under ``controls`` [K, T, m]: the
    standard deviation across members of their rollouts [K, T+1, n], and of their one-step
    predictions from every state the ensemble mean's rollout visits before step T [K, T, n].
    Each deviation is taken from member 0's prediction first, so that float32 keeps the
    digits of a disagreement far smaller than the states."""
    members = (ensemble.in_axes(),)
    count, steps, n = x0.shape[0], controls.shape[1], x0.shape[-1]
    rolled = eqx.filter_vmap(
        lambda model: predict_trajectories(model, x0, controls, dt), in_axes=members, axis_size=ensemble.size
    )(ensemble.stacked)
    visited = rolled.mean(0)[:, :-1].reshape(-1, n)
    inputs = controls.reshape(-1, controls.shape[-1])
    one = eqx.filter_vmap(
        lambda model: one_step_predictions(model, visited, inputs, dt), in_axes=members, axis_size=ensemble.size
    )(ensemble.stacked)
    return _spread(rolled), _spread(one).reshape(count, steps, n)


def _spread(predicted):
    """The standard deviation across members (axis 0), of the deviations from member 0."""
    return (predicted - predicted[:1]).std(0)


def rollout_bytes(members: int, steps: int, state_dim: int, itemsize: int) -> int:
    """What one trajectory of ``steps`` steps holds at most, in a chunk of :func:`summarise_members`."""
    return (steps + 1) * state_dim * (members * itemsize * ROLLOUT_PER_MEMBER + ROLLOUT_HOST)


def estimate_bytes(members: int, steps: int, state_dim: int, itemsize: int) -> int:
    """What one initial state of ``steps`` steps holds at most, in a chunk of :func:`estimate_errors`."""
    return (steps + 1) * state_dim * (members * itemsize * ESTIMATE_PER_MEMBER + ESTIMATE_HOST)


def _chunks(count: int, chunk: int | None):
    """(first, rows, taken) per chunk: ``rows`` the ``chunk`` indices to predict (past ``count``,
    copies of the last), ``taken`` how many of them are new."""
    size = count if chunk is None else max(1, min(int(chunk), count))
    for first in range(0, count, size):
        taken = min(size, count - first)
        rows = np.minimum(np.arange(first, first + size), count - 1)
        yield first, rows, taken


def predict_members(ensemble: Ensemble, states, controls, dt, mask=None):
    """(predicted [M, N, T+1, n], one-step predictions [M, N*T, n], max power violation [M]), float64.

    ``dt`` is one step or one per transition [N, T]; ``mask`` [N, T] marks the transitions
    that are data (ragged trajectories). One compiled program maps over the members.
    """
    states = jax.device_put(np.asarray(states))
    controls = jax.device_put(np.asarray(controls))
    limit = step_limit(dt, states.dtype)
    dt = to_device(dt, states.dtype)
    weights = None if mask is None else to_device(mask, states.dtype)
    predicted, one_step, power = jax.block_until_ready(_members_program(ensemble, states, controls, dt, weights, limit))
    return np.asarray(predicted, np.float64), np.asarray(one_step, np.float64), np.asarray(power, np.float64)


@dataclasses.dataclass(frozen=True)
class MemberSummary:
    """What the metrics, ``--out`` and ``--plot`` need of the members' predictions, without them.

    ``mean``, ``std``, ``centre`` and ``half`` (the uncalibrated band) are [N, T+1, n];
    ``one_step_mean`` [N*T, n]; ``rollout_norms`` [M, N, T] is ||x^_t - x_t|| of each member at
    t = 1..T, ``one_step_norms`` [M, N*T] its one-step errors' norms; ``power`` [M] each member's
    largest power violation; ``members`` [M, N, T+1, n] the predictions themselves, if kept.
    All float64.
    """

    mean: np.ndarray
    std: np.ndarray
    centre: np.ndarray
    half: np.ndarray
    one_step_mean: np.ndarray
    rollout_norms: np.ndarray
    one_step_norms: np.ndarray
    power: np.ndarray
    members: np.ndarray | None = None


def summarise(states, predicted, one_step, power, *, keep_members: bool = False) -> MemberSummary:
    """The :class:`MemberSummary` of predictions held whole (as :func:`predict_members` gives them)."""
    states = np.asarray(states, np.float64)
    predicted = np.asarray(predicted, np.float64)
    one_step_mean, one_step_norms = _one_step_rows(states, np.asarray(one_step, np.float64))
    mean, std, centre, half, rollout_norms = _rollout_rows(states, predicted)
    return MemberSummary(
        mean,
        std,
        centre,
        half,
        one_step_mean.reshape(-1, states.shape[-1]),
        rollout_norms,
        one_step_norms.reshape(len(predicted), -1),
        np.asarray(power, np.float64),
        predicted if keep_members else None,
    )


# Each figure of a trajectory is computed from that trajectory's predictions alone, so chunks of
# trajectories give the bits the whole set gives (tests/test_memory_bound.py).


def _one_step_rows(states: np.ndarray, one_step: np.ndarray):
    """(the members' mean one-step prediction [k, T, n], each member's one-step error norms [M, k, T])
    from ``one_step`` [M, k*T, n] of the trajectories ``states`` [k, T+1, n], float64."""
    k, T1, n = states.shape
    nxt = states[:, 1:].reshape(-1, n)
    norms = np.stack([np.linalg.norm(m - nxt, axis=-1) for m in one_step]).reshape(len(one_step), k, T1 - 1)
    return one_step.mean(0).reshape(k, T1 - 1, n), norms


def _rollout_rows(states: np.ndarray, predicted: np.ndarray, *, overwrite: bool = False):
    """(mean, std, centre, half [k, T+1, n], each member's rollout error norms [M, k, T]) of the
    members' ``predicted`` [M, k, T+1, n] for the trajectories ``states`` [k, T+1, n], float64.
    With ``overwrite``, the band's quantiles reorder ``predicted`` along its member axis in place
    instead of copying it."""
    norms = np.stack([np.linalg.norm(m[:, 1:] - states[:, 1:], axis=-1) for m in predicted])
    mean, std = predicted.mean(0), predicted.std(0)
    centre, half = band(predicted, overwrite=overwrite)
    return mean, std, centre, half, norms


def summarise_members(
    ensemble: Ensemble, states, controls, dt, mask=None, *, chunk: int | None = None, keep_members: bool = False
) -> MemberSummary:
    """Every member's predictions of every trajectory, summarised (:class:`MemberSummary`),
    ``chunk`` trajectories at a time (all at once without it).

    Each chunk is one call of the same compiled program (the last padded with copies of its
    last trajectory), and of its predictions only the summary is kept, so what the members'
    predictions hold at once is ``chunk`` trajectories' (:func:`rollout_bytes` each): on the
    host, the one-step predictions are summarised and let go before the rollouts are copied
    from the device. The figures are those of the whole set up to float32 rounding: XLA's
    products over a batch of another size may round differently (tests/test_memory_bound.py).
    """
    states, controls = np.asarray(states), np.asarray(controls)
    dt = np.asarray(dt, states.dtype)
    N, T1, n = states.shape
    M = ensemble.size
    mean, std, centre, half = (np.empty((N, T1, n)) for _ in range(4))
    one_step_mean = np.empty((N, T1 - 1, n))
    rollout_norms, one_step_norms = np.empty((M, N, T1 - 1)), np.empty((M, N, T1 - 1))
    members = np.empty((M, N, T1, n)) if keep_members else None
    power = np.full(M, -np.inf)
    limit = step_limit(dt, states.dtype)  # the whole recording's, so every chunk steps alike
    for first, rows, taken in _chunks(N, chunk):
        pick = slice(None) if taken == N else rows  # one chunk: the arrays as given
        steps = jax.device_put(dt if dt.ndim == 0 else dt[pick])
        weights = None if mask is None else jax.device_put(np.asarray(np.asarray(mask)[pick], states.dtype))
        predicted, one_step, most = _members_program(
            ensemble, jax.device_put(states[pick]), jax.device_put(controls[pick]), steps, weights, limit
        )
        here = slice(first, first + taken)
        truth = np.asarray(states[here], np.float64)
        power = np.maximum(power, np.asarray(most, np.float64))
        # One array on the host at a time, each let go on the device once copied: the first
        # ``taken`` trajectories' transitions are the first taken * T rows.
        one_step = np.asarray(one_step, np.float64)[:, : taken * (T1 - 1)]
        one_step_mean[here], one_step_norms[:, here] = _one_step_rows(truth, one_step)
        del one_step
        predicted = np.array(predicted, np.float64)[:, :taken]  # a copy of its own: the band may reorder it
        if members is not None:
            members[:, here] = predicted
        mean[here], std[here], centre[here], half[here], rollout_norms[:, here] = _rollout_rows(
            truth, predicted, overwrite=True
        )
        del predicted
    return MemberSummary(
        mean,
        std,
        centre,
        half,
        one_step_mean.reshape(-1, n),
        rollout_norms,
        one_step_norms.reshape(M, -1),
        power,
        members,
    )


def simulate_hidden_members(ensemble: Ensemble, states, controls, steps) -> np.ndarray:
    """Every member's simulation of whole records, each from its own estimate of the hidden start
    (:func:`phctl.training.simulate_hidden`: states [N, T+1, n] measured, controls [N, T, m],
    steps [N, T]); [M, N, T+1, n + hidden], float64. One compiled program, run once per member:
    a member's hidden coordinates are its own (identified only up to an affine map), so the
    members are simulated apart and only their measured coordinates are comparable."""
    from .training import simulate_hidden

    limit = step_limit(np.asarray(steps), np.asarray(states).dtype)
    return np.stack(
        [
            np.asarray(simulate_hidden(ensemble.member(i), states, controls, steps, max_step=limit), np.float64)
            for i in range(ensemble.size)
        ]
    )


def rollout_calibration(predicted: np.ndarray, states, mask=None) -> dict:
    """The band's calibration from the members' rollouts ``predicted`` [M, N, T+1, n] of ``states``
    [N, T+1, n]: the scales, the coverage before and after, and the rollout ratio. All of
    :func:`fit_calibration` but its one-step ratio, which is what an ensemble with hidden
    coordinates is calibrated by (its ``predicted``: whole simulations of the measured
    coordinates; a one-step prediction would need the hidden state)."""
    states = np.asarray(states, np.float64)
    scales = calibration_scales(states, predicted, mask)
    centre, half = band(predicted)
    valid = _valid_states(states, mask)
    rollout_ratio = _rms_ratio((predicted.mean(0) - states)[:, 1:][valid], predicted.std(0)[:, 1:][valid])
    return {
        "level": LEVEL,
        "scales": [float(s) for s in scales],
        "coverage_before": _share_inside(states, centre, half, mask),
        "coverage_after": _share_inside(states, centre, half * scales, mask),
        "rollout_ratio": [float(r) for r in rollout_ratio],
    }


def band(
    predicted: np.ndarray, scales: np.ndarray | None = None, *, overwrite: bool = False
) -> tuple[np.ndarray, np.ndarray]:
    """(centre, half-width) of the members' central 90% band, per coordinate and time.

    ``predicted`` is [M, ..., n]; ``scales`` [n] (a calibration) multiply the half-width.
    ``overwrite`` lets the quantiles reorder ``predicted`` along axis 0 instead of copying it
    (the same bits).
    """
    lo, hi = np.quantile(predicted, [(1 - LEVEL) / 2, (1 + LEVEL) / 2], axis=0, overwrite_input=overwrite)
    half = (hi - lo) / 2
    return (lo + hi) / 2, half if scales is None else half * np.asarray(scales)


def _valid_states(states: np.ndarray, mask: np.ndarray | None) -> np.ndarray:
    """[N, T] of the predicted states t = 1..T that are data."""
    return np.ones(states.shape[:2], bool)[:, 1:] if mask is None else np.asarray(mask, bool)


def coverage(states, predicted, mask=None, scales=None) -> float:
    """The share of true states, per coordinate and time t >= 1, inside the band."""
    return _share_inside(states, *band(predicted, scales), mask)


def _share_inside(states, centre, half, mask) -> float:
    inside = np.abs(np.asarray(states) - centre) <= half
    return float(inside[:, 1:][_valid_states(states, mask)].mean())


def calibration_scales(states, predicted, mask=None) -> np.ndarray:
    """Per coordinate, the factor on the band's half-width that makes 90% of ``states`` fall inside.

    Fitted on held-out data the ensemble did not train on. A coordinate whose band has no
    width (members that agree exactly there, as known parts do) keeps factor 1.
    """
    centre, half = band(predicted)
    err = np.abs(np.asarray(states) - centre)[:, 1:]
    half = half[:, 1:]
    valid = _valid_states(states, mask)
    scales = np.ones(states.shape[-1])
    for j in range(states.shape[-1]):
        h, e = half[..., j][valid], err[..., j][valid]
        if not np.any(h > 0):
            continue
        z = np.where(h > 0, e / np.where(h > 0, h, 1.0), np.where(e > 0, np.inf, 0.0))
        s = float(np.quantile(z, LEVEL))
        scales[j] = s if np.isfinite(s) and s > 0 else 1.0
    return scales


def ensemble_metrics(states, predicted, one_step, power, *, mask=None, scales=None) -> dict:
    """The metrics of the ensemble mean, each member's, the spread and the band's coverage.

    ``states`` [N, T+1, n] are the true states; ``predicted``, ``one_step`` and ``power``
    as :func:`predict_members` gives them.
    """
    return summary_metrics(states, summarise(states, predicted, one_step, power), mask=mask, scales=scales)


def summary_metrics(states, summary: MemberSummary, *, mask=None, scales=None) -> dict:
    """:func:`ensemble_metrics` from a :class:`MemberSummary` of the predictions (the same bits)."""
    states = np.asarray(states, np.float64)
    N, T1, n = states.shape
    nxt = states[:, 1:].reshape(-1, n)
    prev = states[:, :-1].reshape(-1, n)
    w = np.ones(N * (T1 - 1)) if mask is None else np.asarray(mask, np.float64).reshape(-1)
    valid = _valid_states(states, mask)

    def over_transitions(norms):
        return float(np.sum(norms * w) / np.sum(w))

    def over_rollout(norms):
        return float(norms[valid].mean())

    mean = summary.mean
    members = [
        {"one_step_error": over_transitions(one), "rollout_error": over_rollout(rolled)}
        for one, rolled in zip(summary.one_step_norms, summary.rollout_norms)
    ]
    metrics = {
        "one_step_error": over_transitions(np.linalg.norm(summary.one_step_mean - nxt, axis=-1)),
        "identity_one_step_error": float(np.sum(np.linalg.norm(nxt - prev, axis=-1) * w) / np.sum(w)),
        "one_step_share": float(one_step_share(summary.one_step_mean, prev, nxt, w)),
        "rollout_error": over_rollout(np.linalg.norm(mean[:, 1:] - states[:, 1:], axis=-1)),
        "rollout_share": float(rollout_share(mean, states, valid)),
        "mean_state_norm": float(np.linalg.norm(states[:, 1:], axis=-1)[valid].mean()),
        "max_power_violation": float(np.max(summary.power)),
        "members": members,
        "median_member_rollout_error": float(np.median([m["rollout_error"] for m in members])),
        "spread": float(summary.std[:, 1:][valid].mean()),
    }
    centre, half = summary.centre, summary.half  # a calibration only scales the half-width
    metrics["coverage_90"] = _share_inside(states, centre, half if scales is None else half * scales, mask)
    if scales is not None:
        metrics["coverage_90_uncalibrated"] = _share_inside(states, centre, half, mask)
    return metrics


def fit_calibration(ensemble: Ensemble, states, controls, dt, mask=None) -> dict:
    """Calibrate the band on held-out data of the ensemble's own system.

    Returns ``{"level", "scales", "coverage_before", "coverage_after"}``: the scales
    (:func:`calibration_scales`) and the band's coverage of ``states`` without and with them.
    """
    predicted, one_step, _ = predict_members(ensemble, states, controls, dt, mask)
    states = np.asarray(states, np.float64)
    valid = _valid_states(states, mask)
    one_step_ratio = _rms_ratio(
        one_step.mean(0) - states[:, 1:].reshape(-1, states.shape[-1]), one_step.std(0), valid.reshape(-1)
    )
    fitted = rollout_calibration(predicted, states, mask)
    rollout_ratio = fitted.pop("rollout_ratio")  # the keys in the order objects have stored them
    return {**fitted, "one_step_ratio": [float(r) for r in one_step_ratio], "rollout_ratio": rollout_ratio}


def _rms_ratio(error: np.ndarray, spread: np.ndarray, valid: np.ndarray | None = None) -> np.ndarray:
    """Per coordinate, the RMS of the mean's error over the RMS of the members' standard deviation
    (1 where the members agree exactly)."""
    if valid is not None:
        error, spread = error[valid], spread[valid]
    num, den = np.sqrt(np.mean(error**2, axis=0)), np.sqrt(np.mean(spread**2, axis=0))
    return np.where(den > 0, num / np.where(den > 0, den, 1.0), 1.0)


def estimate_errors(
    ensemble: Ensemble,
    x0: np.ndarray,
    dt: float,
    steps: int,
    one_step_ratio: np.ndarray,
    rollout_ratio: np.ndarray,
    *,
    chunk: int | None = None,
) -> dict:
    """The expected one-step and rollout errors of the ensemble mean, before any data of its system.

    Every member predicts ``steps`` steps from each initial state ``x0`` [K, n] (drawn like
    the parts' training data) with zero inputs, and one step from every state the ensemble
    mean's rollout visits on the way: the one-step error is measured over the states of a
    trajectory too, and a composite's trajectories leave the parts' data (a coupled part
    moves less, or more, than it did alone). The members' standard deviation, per coordinate,
    times its part's ratio of error to spread on the part's held-out data
    (``one_step_ratio``, ``rollout_ratio``) estimates the error of the mean there; the
    estimates are the mean norms of those vectors, as ``rollout`` measures them.

    ``chunk`` initial states are predicted at a time (all at once without it), each chunk by
    the same compiled program (the last padded with copies of its last state), and of each
    only the norms are kept: :func:`estimate_bytes` per state at once. The figures are those of
    one chunk up to float32 rounding (XLA's products of a batch of another size may round
    differently).
    """
    count = len(x0)
    dtype = current_dtype()
    x0 = np.asarray(x0, dtype)
    one_ratio, roll_ratio = np.asarray(one_step_ratio), np.asarray(rollout_ratio)
    one_norms, roll_norms, spread = (np.empty((count, steps)) for _ in range(3))
    finite = True
    controls = None
    step = to_device(dt, dtype)
    for first, rows, taken in _chunks(count, chunk):
        if controls is None:  # the same zero inputs for every chunk
            controls = jax.device_put(np.zeros((len(rows), steps, ensemble.control_dim), dtype))
        rolled, one = _estimate_program(ensemble, jax.device_put(x0[rows]), controls, step)
        rolled = np.asarray(rolled, np.float64)[:taken]
        one = np.asarray(one, np.float64)[:taken]
        finite = finite and bool(np.all(np.isfinite(rolled)) and np.all(np.isfinite(one)))
        here = slice(first, first + taken)
        one_norms[here] = np.linalg.norm(one * one_ratio, axis=-1)
        roll_norms[here] = np.linalg.norm(rolled[:, 1:] * roll_ratio, axis=-1)
        spread[here] = rolled[:, 1:].mean(-1)  # per state and time: the mean of these is the mean spread
        del rolled, one
    return {
        "one_step_error": float(one_norms.mean()),
        "rollout_error": float(roll_norms.mean()),
        "spread": float(spread.mean()),
        "states": count,
        "steps": steps,
        "finite": finite,
    }

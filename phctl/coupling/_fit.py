"""Learning a constant composition matrix C from a few transitions (paper section 5.2).

Each transition (x, u, x') of the composite system gives n_c linear equations in
the free entries of C:

    (x' - x) / dt - [(J~ - R) grad H + G u](x, u)  ~=  C grad H(x)

Every fit weights each coordinate's residual by 1 / its scale (:func:`coupling_scale`: the
spread of that coordinate in the data), so C does not depend on the units of the state: with
each coordinate multiplied by s_i (S = diag(s)), the fit gives S C S, the same C in the new
units. Unweighted, the coordinates with the largest numbers would decide it.

(the paper's displayed equation prints "+ G u": a sign typo). C is skew-symmetric
with zero diagonal blocks, so the unknowns are the entries above the diagonal in
the off-diagonal blocks that ``block_mask`` allows.
"""

from __future__ import annotations

import math

import equinox as eqx
import jax
import jax.flatten_util
import jax.numpy as jnp
import numpy as np

from .._runtime.host import to_device
from ..errors import InvalidInputError, UsageError
from ..models import units_of
from ..systems import SparseCoupling
from ..systems.composite import Composite
from ..systems.coupling_matrix import block_offsets
from ._solver import gauss_newton


def free_entries(dims: tuple[int, ...], block_mask: np.ndarray | None = None) -> list[tuple[int, int]]:
    """(a, b) with a < b in an allowed off-diagonal block: the unknowns of C."""
    k = len(dims)
    if block_mask is None:
        block_mask = ~np.eye(k, dtype=bool)
    block_mask = np.asarray(block_mask, dtype=bool)
    if block_mask.shape != (k, k):
        raise InvalidInputError(f"coupling mask has shape {block_mask.shape}; {k} subsystems need ({k}, {k})")
    o = block_offsets(dims)
    entries = []
    for bi in range(k):
        for bj in range(bi + 1, k):
            if block_mask[bi, bj] or block_mask[bj, bi]:
                entries.extend((a, b) for a in range(o[bi], o[bi + 1]) for b in range(o[bj], o[bj + 1]))
    return entries


def chain_mask(k: int) -> np.ndarray:
    """Neighbours only: subsystem i may couple to i - 1 and i + 1."""
    i = np.arange(k)
    return np.abs(i[:, None] - i[None, :]) == 1


def min_transitions(dims: tuple[int, ...], block_mask: np.ndarray | None = None) -> int:
    return max(1, math.ceil(len(free_entries(dims, block_mask)) / sum(dims)))


def coupling_scale(subsystems, states) -> np.ndarray:
    """Each composite coordinate's scale for the fits' residuals: its standard deviation over
    ``states`` [..., n_c]; where it does not vary there, the submodel's own stored scale
    (``PHNNConfig.units``), else 1."""
    states = np.asarray(states, np.float64).reshape(-1, sum(s.state_dim for s in subsystems))
    stored = []
    for s in subsystems:
        units = units_of(s)
        stored.extend(units.scale if units is not None else [1.0] * s.state_dim)
    spread = states.std(0)
    return np.where(np.isfinite(spread) & (spread > 0), spread, np.asarray(stored, np.float64))


def state_coupling_units(subsystems, states) -> tuple[np.ndarray, np.ndarray, float]:
    """The units of a state-dependent term C_phi(x) fitted to ``states`` [..., n_c]
    (:class:`phctl.models.StateCoupling`): each coordinate's mean, its
    :func:`coupling_scale`, and the composite's time x energy scale, the geometric mean of
    time_scale x energy_scale over the submodels with units (1 if none has). With every
    coordinate multiplied by its own factor, time by tau and every part's energy unit alike,
    the term in the new units is S C_phi S / (tau kappa), as a constant C is."""
    n = sum(s.state_dim for s in subsystems)
    states = np.asarray(states, np.float64).reshape(-1, n)
    products = [units.time_scale * units.energy_scale for units in map(units_of, subsystems) if units is not None]
    time_energy = float(np.exp(np.mean(np.log(products)))) if products else 1.0
    return states.mean(0), coupling_scale(subsystems, states), time_energy


def _weights(subsystems, x, scale) -> np.ndarray:
    """1 / scale per coordinate (``scale`` given, or :func:`coupling_scale` of ``x``)."""
    scale = coupling_scale(subsystems, x) if scale is None else np.asarray(scale, np.float64)
    if scale.shape != (sum(s.state_dim for s in subsystems),) or not np.all(np.isfinite(scale) & (scale > 0)):
        raise InvalidInputError("coupling scale: one finite positive scale per composite coordinate is needed")
    return 1.0 / scale


@eqx.filter_jit
def _gradients_and_drift(uncoupled: Composite, x, u):
    h = jax.vmap(uncoupled.grad_hamiltonian)(x)
    drift = jax.vmap(uncoupled.uncoupled_vector_field_from_grad)(x, h, u)
    return h, drift


@eqx.filter_jit
def _gradients_drift_and_known(uncoupled: Composite, fixed: Composite, x, u):
    """``_gradients_and_drift`` and the known coupling's term C_known h, in one program."""
    h, drift = _gradients_and_drift(uncoupled, x, u)
    return h, drift, jax.vmap(fixed.apply_coupling)(h)


def fit_coupling_lstsq(subsystems, x, u, xn, dt, block_mask: np.ndarray | None = None, *, scale=None) -> np.ndarray:
    """Least-squares C (float64, exactly skew-symmetric) from transitions x, u -> xn (dt: one, or [N, 1]),
    each coordinate's residual over its ``scale`` (default :func:`coupling_scale` of ``x``)."""
    subsystems = tuple(subsystems)
    dims = tuple(s.state_dim for s in subsystems)
    nc = sum(dims)
    entries = free_entries(dims, block_mask)
    if not entries:
        return np.zeros((nc, nc))
    N = x.shape[0]
    need = min_transitions(dims, block_mask)
    if N < need:
        raise UsageError(
            f"{N} transition(s) give {N * nc} equations for {len(entries)} unknown entries of C; "
            f"use transitions {need} or more, or a mask / chain that allows fewer blocks",
            param=("transitions", "mask", "chain"),
        )
    coef, rank = _least_squares(subsystems, x, u, xn, dt, entries, _weights(subsystems, x, scale))
    if rank < len(entries):
        raise InvalidInputError(
            f"the {N} transition(s) determine only {rank} of the {len(entries)} unknown entries of C; "
            "use more transitions, or a mask / chain that allows fewer blocks",
            param=("transitions", "mask", "chain"),
        )
    return _skew((nc, nc), entries, coef)


def _skew(shape, entries, values) -> np.ndarray:
    """The float64 skew-symmetric matrix with ``values`` at ``entries`` (a, b) and minus them at (b, a)."""
    C = np.zeros(shape)
    if len(entries):
        a, b = (np.array(e) for e in zip(*entries))
        values = np.asarray(values, np.float64)
        C[a, b], C[b, a] = values, -values
    return C


def _least_squares(subsystems, x, u, xn, dt, unknown, w, base: SparseCoupling | None = None):  # noqa: PLR0913 - the data (x, u, x', dt), the unknowns and the weights
    """The least-squares gains g_k of C = base + sum_k g_k (e_a e_b^T - e_b e_a^T), (a, b) =
    ``unknown[k]``, on the forward difference, each coordinate's residual times its weight ``w``:
    (g, the rank of the problem). The one least-squares problem of C: with no ``base`` the
    unknowns are C's free entries (:func:`fit_coupling_lstsq`), else the gains of
    :func:`fit_gains`. Solved in float64 on the host."""
    nc = sum(s.state_dim for s in subsystems)
    uncoupled = Composite(subsystems, np.zeros((nc, nc)))
    if base is None:
        h, drift = _gradients_and_drift(uncoupled, *to_device((x, u)))
        known = None
    else:
        h, drift, known = _gradients_drift_and_known(uncoupled, Composite(subsystems, base), *to_device((x, u)))
    h, drift = np.asarray(h, np.float64), np.asarray(drift, np.float64)
    target = (np.asarray(xn, np.float64) - np.asarray(x, np.float64)) / dt - drift
    if known is not None:
        target = target - np.asarray(known, np.float64)
    N = h.shape[0]
    A = np.zeros((N, nc, len(unknown)))
    for k, (a, b) in enumerate(unknown):
        A[:, a, k] = h[:, b]
        A[:, b, k] = -h[:, a]
    A, target = (A * w[:, None]).reshape(N * nc, -1), (target * w).reshape(-1)
    g, _, rank, _ = np.linalg.lstsq(A, target, rcond=None)
    return g, rank


def _newton_direction(residual, c):
    """The Gauss-Newton step -J^+ r of ``residual`` at ``c``: r and its Jacobian J (forward
    mode, a few unknowns against many residuals) from one linearisation, which evaluates the
    residual once by construction (``jacfwd`` beside a second call left that to XLA)."""
    r, tangent = jax.linearize(residual, c)
    J = jax.vmap(tangent, out_axes=1)(jnp.eye(c.shape[0], dtype=c.dtype))
    return jnp.linalg.lstsq(J, -r)[0]


@eqx.filter_jit
def _window_step(subsystems, c, x0, fixed, measured, u, xs, dts, w, *, entries):  # noqa: PLR0913 - a compiled step: each argument is a traced array
    """One Gauss-Newton step on the windows' K-step RK4 residual (multiple shooting).

    The unknowns are the free entries c of C (the entries ``fixed`` held) and each
    window's initial state x0 (its shooting node, started at the ``measured`` one): a
    noisy first state would otherwise bias C, as nothing else could explain its error.
    Every residual, the node's against its measurement included, is over its dt, and each
    coordinate's times its weight ``w``.
    """
    from ..integrate import rk4_rollout

    a, b, nc = entries
    scale = dts[:, :1, None]

    def residual(unknowns):
        c, x0 = unknowns
        vals = jnp.concatenate([c, fixed])
        model = Composite(subsystems, SparseCoupling.from_upper((nc, nc), np.array(a), np.array(b), vals))
        pred = jax.vmap(lambda x, uu, dd: rk4_rollout(model.vector_field, x, uu, dd))(x0, u, dts)
        err = jnp.concatenate([pred[:, :1] - measured[:, None], pred[:, 1:] - xs], axis=1)
        return (err * w / jnp.concatenate([scale, dts[..., None]], axis=1)).reshape(-1)

    flat, unflatten = jax.flatten_util.ravel_pytree((c, x0))
    r = lambda v: residual(unflatten(v))  # noqa: E731
    return unflatten(_newton_direction(r, flat))


def _refine_on_windows(subsystems, c, fixed, windows, a, b, nc: int, w, iterations: int = 8):  # noqa: PLR0913 - the fit's unknowns, data and weights
    """Gauss-Newton from the free values ``c`` on the K-step residual of ``windows``, weighted by ``w``."""
    x0, u, xs = to_device(tuple(windows[:3]))
    dtype = x0.dtype
    fixed, dts, w = np.asarray(fixed, dtype), np.asarray(windows[3], dtype), np.asarray(w, dtype)
    entries = (tuple(int(i) for i in a), tuple(int(j) for j in b), nc)

    def step(c, nodes):
        return _window_step(subsystems, c, nodes, fixed, x0, u, xs, dts, w, entries=entries)

    c, _ = gauss_newton(step, (np.asarray(c, dtype), np.asarray(x0)), iterations)
    return np.asarray(c, np.float64)


def refine_coupling_rk4(  # noqa: PLR0913 - the data (x, u, x', dt), the start and the fit's options
    subsystems,
    x,
    u,
    xn,
    dt: float,
    C0: np.ndarray,
    block_mask: np.ndarray | None = None,
    *,
    iterations: int = 8,
    scale=None,
) -> np.ndarray:
    """Gauss-Newton on the RK4 one-step residual, started from ``C0`` (the least-squares fit).

    The forward difference (x' - x) / dt in the least-squares equations carries an
    O(dt) bias; the residual RK4(x, u; C) - x' has none, and is nearly linear in C,
    so a few steps converge. Computed in the dtype of ``x``; each coordinate's residual over
    its ``scale`` (default :func:`coupling_scale` of ``x``).
    """
    subsystems = tuple(subsystems)
    dims = tuple(s.state_dim for s in subsystems)
    entries = free_entries(dims, block_mask)
    if not entries:
        return np.asarray(C0)
    a, b = (np.array(e) for e in zip(*entries))
    c = _refine_one_step(
        subsystems,
        np.asarray(C0)[a, b],
        np.zeros(0),
        (x, u, xn, dt),
        entries,
        _weights(subsystems, x, scale),
        iterations,
    )
    return _skew(np.shape(C0), entries, c)


def _refine_one_step(subsystems, c, fixed, data, entries, w, iterations: int = 8) -> np.ndarray:  # noqa: PLR0913 - the fit's unknowns, data and weights
    """Gauss-Newton from the free values ``c`` (of ``entries``; the values ``fixed`` of the
    entries after them held) on the RK4 one-step residual of ``data`` = (x, u, x', dt), weighted
    by ``w``; computed in the dtype of x. The one-step sibling of :func:`_refine_on_windows`."""
    x, u, xn = to_device(tuple(data[:3]))
    dtype = x.dtype
    fixed, dt, w = np.asarray(fixed, dtype), np.asarray(data[3], dtype), np.asarray(w, dtype)
    key = (tuple(int(e[0]) for e in entries), tuple(int(e[1]) for e in entries), sum(s.state_dim for s in subsystems))

    def step(c):
        return (_gauss_newton_step(subsystems, c, fixed, x, u, xn, dt, w, entries=key),)

    (c,) = gauss_newton(step, (np.asarray(c, dtype),), iterations)
    return np.asarray(c, np.float64)


@eqx.filter_jit
def _gauss_newton_step(subsystems, c, fixed, x, u, xn, dt, w, *, entries):  # noqa: PLR0913 - a compiled step: each argument is a traced array
    """One Gauss-Newton step on the RK4 one-step residual for the unknowns c, the values
    ``fixed`` of the entries after them held (compiled once per system and shape)."""
    from ..integrate import rk4_step

    a, b, nc = entries

    def residual(c):
        vals = jnp.concatenate([c, fixed])
        model = Composite(subsystems, SparseCoupling.from_upper((nc, nc), np.array(a), np.array(b), vals))
        pred = jax.vmap(lambda xi, ui: rk4_step(model.vector_field, xi, ui, dt))(x, u)
        return ((pred - xn) * w / dt).reshape(-1)

    return _newton_direction(residual, c)


def check_method(method: str) -> None:
    """Refuse a fit method other than 'rk4' and 'euler'."""
    if method not in ("rk4", "euler"):
        raise UsageError(f"method must be 'rk4' or 'euler', got {method!r}", param="method")


def estimate_coupling(  # noqa: PLR0913 - the data (x, u, x', dt) and the fit's options
    subsystems, x, u, xn, dt, block_mask: np.ndarray | None = None, method: str = "rk4", *, windows=None, scale=None
) -> np.ndarray:
    """C from transitions: 'euler' is the paper's least squares, 'rk4' refines it (default).

    ``dt`` is one step or one per transition ([N, 1]). With ``windows`` = (x0, u, xs,
    dts) of K steps (:func:`sample_windows`; x, u, xn then their transitions), 'rk4'
    refines on the K-step rollout's residual instead of the one-step one. Each coordinate's
    residual is over its ``scale`` (default :func:`coupling_scale` of ``x``), so C does not
    depend on the state's units.
    """
    check_method(method)
    scale = 1.0 / _weights(subsystems, x, scale)
    C = fit_coupling_lstsq(subsystems, x, u, xn, dt, block_mask, scale=scale)
    if method == "rk4" and windows is not None:
        entries = free_entries(tuple(s.state_dim for s in subsystems), block_mask)
        if entries:
            a, b = (np.array(e) for e in zip(*entries))
            c = _refine_on_windows(tuple(subsystems), C[a, b], np.zeros(0), windows, a, b, C.shape[0], 1.0 / scale)
            C = _skew(C.shape, entries, c)
    elif method == "rk4":
        C = refine_coupling_rk4(subsystems, x, u, xn, dt, C, block_mask, scale=scale)
    return C


def fit_state_coupling(  # noqa: PLR0913 - the data, then the network's and the fit's own options
    subsystems,
    data,
    dt=None,
    block_mask: np.ndarray | None = None,
    *,
    options=None,
    width: int = 32,
    depth: int = 2,
    on_block=None,
    units=None,
):
    """Learn C_phi(x) (an MLP, skew-symmetric with zero diagonal blocks by construction)
    by Adam on the composite's loss, the submodels frozen. Returns the composite.

    With ``units`` (:func:`state_coupling_units` of the composite data) the network sees the
    standardised state and the loss weighs each coordinate's error over its scale, so the
    fitted term does not depend on the units; without, both are as the data are.

    ``data`` is (x, u, x') transitions of one step ``dt`` (the one-step loss), or
    :class:`phctl.training.Windows` (the multi-step loss over each transition's own
    step; ``dt`` unused): windows of one transition for data with sample times, of K
    for noisy data.
    """
    from ..models import StateCoupling
    from ..training import Monitor, TrainOptions, Windows, fit

    if dt is None and not isinstance(data, Windows):
        raise UsageError("transitions need their step dt (or give windows)", param="dt")
    options = options or TrainOptions(steps=5000)
    subsystems = tuple(subsystems)
    dims = tuple(s.state_dim for s in subsystems)
    nc = sum(dims)
    entries = free_entries(dims, block_mask)
    key = jax.random.split(jax.random.PRNGKey(options.seed))[0]
    term = StateCoupling(nc, entries, width=width, depth=depth, key=key, units=units)
    # Start from C_phi = 0: the last layer's weights and bias at zero.
    last = term.net.layers[-1]
    assert last.bias is not None  # the MLP's last layer has one (eqx.nn.MLP's use_final_bias defaults to True)
    term = eqx.tree_at(
        lambda t: (t.net.layers[-1].weight, t.net.layers[-1].bias),
        term,
        (jnp.zeros_like(last.weight), jnp.zeros_like(last.bias)),
    )
    model = Composite(subsystems, np.zeros((nc, nc)), term)
    spec = jax.tree_util.tree_map(lambda _: False, model)
    spec = eqx.tree_at(lambda m: m.state_coupling, spec, replace=jax.tree_util.tree_map(eqx.is_inexact_array, term))
    return fit(
        model, data, 0.0 if dt is None else float(dt), options, trainable=spec, monitor=Monitor(on_block=on_block)
    ).model


def fit_gains(  # noqa: PLR0913 - the data (x, u, x', dt) and the fit's own options
    subsystems,
    x,
    u,
    xn,
    dt,
    base: SparseCoupling,
    unknown: list[tuple[int, int]],
    method: str = "rk4",
    *,
    windows=None,
    scale=None,
) -> np.ndarray:
    """The unknown gains g_k of C = base + sum_k g_k (e_a e_b^T - e_b e_a^T), (a, b) = unknown[k].

    The known part of C stays fixed, so there are only as many unknowns as unknown gains
    (one transition gives n_c equations): 'euler' is least squares on the forward
    difference, 'rk4' refines it by Gauss-Newton on the RK4 one-step residual, or with
    ``windows`` (as in :func:`fit_coupling`) on their K-step residual. Each coordinate's
    residual is over its ``scale``, as in :func:`estimate_coupling`.
    """
    check_method(method)
    subsystems = tuple(subsystems)
    if not unknown:
        return np.zeros(0)
    nc = sum(s.state_dim for s in subsystems)
    w = _weights(subsystems, x, scale)
    g, rank = _least_squares(subsystems, x, u, xn, dt, unknown, w, base)
    if rank < len(unknown):
        raise InvalidInputError(
            f"the {x.shape[0]} transition(s) determine only {rank} of the {len(unknown)} unknown gains; "
            "use more transitions (or the coordinates they join do not move in these data)",
            param="transitions",
        )
    if method == "euler":
        return g
    rows = np.asarray(base.rows)
    cols = np.asarray(base.cols)
    upper = rows < cols
    fa, fb, fv = rows[upper], cols[upper], np.asarray(base.vals, np.float64)[upper]
    if windows is not None:
        a = np.array([e[0] for e in unknown] + list(fa))
        b = np.array([e[1] for e in unknown] + list(fb))
        return _refine_on_windows(subsystems, g, fv, windows, a, b, nc, w)
    return _refine_one_step(subsystems, g, fv, (x, u, xn, dt), list(unknown) + list(zip(fa, fb)), w)

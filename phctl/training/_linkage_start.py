"""The start of a linkage's mass M(q) and potential V(q): inverse dynamics on a generic basis
(docs/linkages.md, "The start").

With ``--mass constant|configuration``, H = v^T M(q) v / 2 + V(q) and the motion is Lagrange's

    d(M(q) v)/dt - d(v^T M(q) v / 2)/dq + grad V(q) + F v = B u,

linear in M, V, the joints' viscous friction F and the input map B once M and V are sums of
basis functions of the positions: for each position its harmonics 1, cos q, sin q (a periodic
one) or 1, z, z^2 (z standardised), and the products of two coordinates' (nothing specific to
any linkage: the two-link arm's cos q2 and cos(q1 + q2) are among them, and so are a cart's
z^2). Integrated over segments of the linear start's windows (:func:`_fit`), the equations
are rows of a linear least squares in float64, on the host. A known input map fixes the scale (B = E, the torques
on the right); a learned one leaves it free ((c M, c V, c F, c B) fit equally), and the mean
of M over the visited configurations, in the standardised unit mass, is set to I: the scale
the networks start at. The solution is then refined on the segments' simulation error
(:func:`_simulation_refined`), where the velocities' noise no longer biases it.

The fit is then distilled into the model: M(q) at the visited configurations, made positive
definite, as the last layer of the mass network (L(q) - I, a linear least squares on the
hidden layers' features); V as the weights of the model's own harmonics where it has them
(``PHNNConfig.potential_harmonics``: the same functions, so exactly), else grad V as the last
layer of the potential's network (least squares on the features' gradients), then that network
whole by L-BFGS on the accelerations its grad V gives (:func:`_fitted_potential`); F and B as
R's and G's constants. The mass network's hidden layers stay as drawn.

With the velocities hidden (``--velocities --hidden d``: the data hold the angles alone),
:func:`hidden_velocities_start` runs the same start on the angles' central differences and fits
the hidden start's encoder to them.
"""

from __future__ import annotations

import dataclasses
import functools

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax

from ..integrate import rk4_rollout
from ..models import MASS_EPS, PHNN, harmonic_orders, harmonic_values
from ._linear import prepared
from ._refine import lbfgs_steps
from ._windows import Windows

SEGMENTS = 4096  # segments at most (evenly spaced) of the windows
SEGMENT = 16  # transitions per segment (at most the windows' horizon)


def _device(a, dtype) -> jax.Array:
    """``a`` cast to ``dtype`` on the host, then put on the device: ``jnp.asarray(a, dtype)`` of a
    float64 host array casts on the device instead, a program compiled for each shape."""
    return jax.device_put(np.asarray(a, dtype))


def _segments(windows: Windows, length: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(states [W, L+1, n], steps [W, L], controls [W, L, m]): segments of ``length``
    transitions of the windows (windows with a masked sample left out), at most SEGMENTS."""
    states, controls, steps = (np.asarray(a, np.float64) for a in (windows.states, windows.controls, windows.steps))
    starts = np.asarray(windows.starts)
    K = windows.horizon
    if windows.weights is not None:
        idx = starts[:, 1:] + np.arange(1, K + 1)
        starts = starts[np.all(np.asarray(windows.weights)[starts[:, :1], idx] > 0, axis=(1, 2))]
    offsets = np.arange(0, K - length + 1, max(1, length // 2))
    rows = np.repeat(starts[:, 0], len(offsets))
    first = (starts[:, 1:] + offsets).reshape(-1)
    if first.size > SEGMENTS:
        keep = np.linspace(0, first.size - 1, SEGMENTS).round().astype(int)
        rows, first = rows[keep], first[keep]
    t = first[:, None] + np.arange(length + 1)
    return states[rows[:, None], t], steps[rows[:, None], t[:, :-1]], controls[rows[:, None], t[:, :-1]]


class _Basis:
    """Functions of the positions q [S, d] (``phctl.models._harmonics``): each coordinate's
    harmonics and products of two."""

    def __init__(self, model: PHNN, constant_only: bool):
        config = model.config
        self.angles = [i in config.angles for i in config.positions]
        units = model.units
        positions = np.asarray(config.positions)
        self.center = np.zeros(len(positions)) if units is None else np.asarray(units.center, np.float64)[positions]
        self.scale = np.ones(len(positions)) if units is None else np.asarray(units.scale, np.float64)[positions]
        self.orders = harmonic_orders(len(positions), constant_only)

    def __len__(self) -> int:
        return len(self.orders)

    def __call__(self, q, xp=np):
        """(phi [S, k], d phi / dq [S, k, d]) at q [S, d], in NumPy (or ``xp``: jax.numpy)."""
        return harmonic_values(q, self.orders, self.angles, self.center, self.scale, xp)


def _symmetric_basis(d: int, pairs: list[int] | None = None, diagonal: bool = False) -> np.ndarray:
    """[r, d, d]: e_a e_b^T + e_b e_a^T for a >= b in np.tril_indices order (e_a e_a^T on the
    diagonal), over ``pairs`` only (default all), only the diagonal with ``diagonal``."""
    out = []
    for a, b in zip(*np.tril_indices(d)):
        if (pairs is None or (a in pairs and b in pairs)) and (a == b or not diagonal):
            E = np.zeros((d, d))
            E[a, b] = E[b, a] = 1.0
            out.append(E)
    return np.asarray(out).reshape(-1, d, d)


def _mass_unit(model: PHNN) -> np.ndarray:
    """k per pair, M0 = K^2 the standardised unit mass (PHNN.mass_matrix's K)."""
    u, config = model.units, model.config
    d = model.state_dim // 2
    if u is None:
        return np.ones(d)
    q, v = np.asarray(config.positions), np.asarray(config.momenta)
    scale = np.asarray(u.scale, np.float64)
    return np.sqrt(float(u.time_scale) * float(u.energy_scale) / (scale[q] * scale[v]))


def _friction_pattern(model: PHNN) -> tuple[list[int], bool]:
    """The pairs whose momenta R acts on (both row and column among its entries), and whether only its diagonal."""
    config = model.config
    if model.dissipation_net is None and model.dissipation_param is None:
        return [], True
    rows, cols = config.dissipation_entries()
    momenta = list(config.momenta)
    pairs = sorted({momenta.index(r) for r, c in zip(rows, cols) if r == c and r in momenta})
    return pairs, config.dissipation_diagonal


def _fit(model: PHNN, windows: Windows):
    """The least squares: (M's coefficients [k, d, d], V's [k], F [d, d], B [d, m] or None,
    the basis, the segments' positions [S, d]), or None without enough segments.

    Lagrange's equations integrated over each segment [t0, t1]: M(q1) v1 - M(q0) v0 -
    int d(v^T M v / 2)/dq dt + int grad V dt + F (q1 - q0) = B int u dt, the integrals of
    the samples by the trapezoidal rule, the friction's exactly by the angles (no velocity
    noise) and the inputs' exactly (held over each step). Over a segment, not from
    differences of two samples: the velocities' noise, divided by the segment's duration
    instead of two steps, no longer drowns M's terms (errors in variables shrink them)."""
    config = model.config
    d, m = model.state_dim // 2, model.control_dim
    q_idx, v_idx = np.asarray(config.positions), np.asarray(config.momenta)
    x, h, u = _segments(windows, min(SEGMENT, windows.horizon))
    W, L1 = x.shape[:2]
    basis = _Basis(model, constant_only=model.mass_net is None)
    k = len(basis)
    E = _symmetric_basis(d)
    pairs, diagonal = _friction_pattern(model)
    EF = _symmetric_basis(d, pairs, diagonal)
    known = config.input_joints
    # A known map too is fitted as a learned one, and its scale then set by B = c E: the
    # torques on the right would make M's terms, noisy, the regressors of exact torques, and
    # shrink them (errors in variables), where the scale fixed on M's mean shrinks nothing.
    inputs_on = config.momenta if known else config.coordinates("input_on")
    driven = [list(v_idx).index(j) for j in inputs_on if j in v_idx] if m else []
    unknowns = k * len(E) + (k - 1) + len(EF) + len(driven) * m
    if W * d < 4 * unknowns:
        return None
    q, v = x[..., q_idx], x[..., v_idx]
    phi, dphi = basis(q.reshape(-1, d))
    phi, dphi = phi.reshape(W, L1, k), dphi.reshape(W, L1, k, d)
    trapezoid = np.zeros((W, L1))
    trapezoid[:, :-1] += h / 2
    trapezoid[:, 1:] += h / 2
    Ev = np.einsum("rij,wtj->wtir", E, v)  # [W, L+1, d, r]
    vEv = np.einsum("wtj,rjl,wtl->wtr", v, E, v)
    ends = phi[:, -1, None, :, None] * Ev[:, -1, :, None, :] - phi[:, 0, None, :, None] * Ev[:, 0, :, None, :]
    kinetic = 0.5 * np.einsum("wt,wtki,wtr->wikr", trapezoid, dphi, vEv)
    dq = np.diff(q, axis=1)
    angles = np.asarray([i in config.angles for i in config.positions])
    dq = np.where(angles, np.mod(dq + np.pi, 2 * np.pi) - np.pi, dq).sum(1)  # [W, d], unwrapped
    columns = [
        (ends - kinetic).reshape(W, d, -1),
        np.einsum("wt,wtki->wik", trapezoid, dphi[:, :, 1:]),
        np.einsum("rij,wj->wir", EF, dq),
    ]
    impulse = np.einsum("wt,wtj->wj", h, u)  # int u dt, u held over each step
    if driven:
        B = np.zeros((W, d, len(driven), m))
        for a, i in enumerate(driven):
            B[:, i, a] = -impulse
        columns.append(B.reshape(W, d, -1))
    A = np.concatenate(columns, -1)  # [W, d, unknowns]
    unit = _mass_unit(model)
    rate = np.ones(d) if model.units is None else np.asarray(model.units.scale, np.float64)[v_idx]
    weight = 1.0 / (unit**2 * rate)  # each joint's equation in the standardised units
    A = (A * weight[None, :, None]).reshape(W * d, -1)
    norms = np.linalg.norm(A, axis=0)
    norms = np.where(norms > 0, norms, 1.0)
    A = A / norms
    # The scale: the mean standardised M over the segments' samples has trace d.
    trace = np.zeros(A.shape[1])
    mean = np.mean(phi, axis=(0, 1))
    for r, Er in enumerate(E):
        trace[np.arange(k) * len(E) + r] = mean * np.trace(Er / np.outer(unit, unit))
    trace = trace / norms
    gram = A.T @ A + 1e-10 * np.trace(A.T @ A) / A.shape[1] * np.eye(A.shape[1])
    kkt = np.block([[gram, trace[:, None]], [trace[None, :], np.zeros((1, 1))]])
    theta = np.linalg.solve(kkt, np.concatenate([np.zeros(A.shape[1]), [float(d)]]))[:-1] / norms
    split = [k * len(E), k - 1, len(EF)]
    E_known = None
    if known:  # B = c E: the torques' unit fixes the scale
        Bfit = np.zeros((d, m))
        Bfit[driven] = theta[sum(split) :].reshape(len(driven), m)
        E_known = np.zeros((d, m))
        E_known[[list(v_idx).index(j) for j in known], np.arange(m)] = 1.0
        c = float(np.sum(Bfit * E_known) / np.sum(E_known**2))
        if not c > 0:
            return None
        theta = theta[: sum(split)] / c
    parts = _Parts(basis, E, EF, d, m, driven, split, E_known)
    refined = _simulation_refined(theta, parts, model, x, h, u)
    if refined is not None and not known:  # back to the scale the trace fixes (the simulation error leaves it free)
        fixed = float(trace @ (refined * norms))
        refined = refined * (float(d) / fixed) if fixed > 0 else None
    if refined is not None and _mostly_positive_definite(parts(refined)[0], phi.reshape(-1, k)):
        theta = refined  # else (a constant M fitted to an arm's rollouts, say) the integrated equations' fit
    Theta, potential, F, B = parts(theta)
    return Theta, potential, F, None if known else B, basis, q.reshape(-1, d)


def _mostly_positive_definite(Theta: np.ndarray, phi: np.ndarray) -> bool:
    """Whether M = sum_k phi_k Theta_k is positive definite at 90% of the samples ``phi`` [S, k] at least."""
    M = np.einsum("sk,kij->sij", phi, Theta)
    return bool(np.isfinite(M).all() and np.mean(np.linalg.eigvalsh(0.5 * (M + np.swapaxes(M, 1, 2)))[:, 0] > 0) >= 0.9)


class _Parts:
    """The least squares' unknowns, flat, as (M's coefficients [k, d, d], V's [k] (its constant
    0), F [d, d], B [d, m]): the known map's B (``known``) is fixed, not among them."""

    def __init__(self, basis, E, EF, d, m, driven, split, known):
        self.basis, self.E, self.EF, self.d, self.m = basis, E, EF, d, m
        self.driven, self.split, self.known = driven, split, known

    def key(self) -> tuple:
        """What the fit's program depends on, hashable."""
        b = self.basis
        arrays = (b.orders, b.center, b.scale, self.E, self.EF, self.known)
        return (tuple(b.angles), self.d, self.m, tuple(self.driven), tuple(self.split),
                *((None, None) if a is None else (a.shape, np.asarray(a).tobytes()) for a in arrays))  # fmt: skip

    def __call__(self, theta, xp=np):
        k, d, m = len(self.basis), self.d, self.m
        a, b, c = np.cumsum(self.split)
        Theta = xp.einsum("kr,rij->kij", theta[:a].reshape(k, len(self.E)), self.E)
        potential = xp.concatenate([xp.zeros((1,), theta.dtype), theta[a:b]])
        F = xp.einsum("r,rij->ij", theta[b:c], self.EF) if len(self.EF) else xp.zeros((d, d), theta.dtype)
        if self.known is not None:
            return Theta, potential, F, xp.asarray(self.known, theta.dtype)
        # The driven rows' entries put in place by a 0/1 selector (exact: each entry is one
        # value times 1 plus zeros), the same in NumPy and JAX.
        rows = np.eye(d)[:, list(self.driven)]
        return Theta, potential, F, xp.asarray(rows, theta.dtype) @ theta[c:].reshape(len(self.driven), m)


REFINE_SEGMENTS = 512  # segments at most (evenly spaced) of the simulation-error fit
REFINE_STEPS = 50  # its Levenberg-Marquardt evaluations at most
REFINE_PROGRAMS_KEPT = 8  # compiled programs of the fit kept in this process (the oldest go)
_refine_programs: dict = {}


def _refine_program(parts: _Parts, q_idx: tuple, v_idx: tuple, angles: tuple):
    """The simulation error's residuals and their Jacobian (forward mode), one jitted function per
    basis, input map and coordinates, kept (REFINE_PROGRAMS_KEPT) so that another recording or
    a second train in this process does not compile it again; the segments, the coefficients
    and the scales are its arguments."""
    # One per mode of 64-bit types too: a jitted function traced in one and called in the other
    # mixes int32 and int64 indices (the tests switch it per test).
    key = (parts.key(), q_idx, v_idx, angles, bool(jax.config.read("jax_enable_x64")))
    if key in _refine_programs:
        return _refine_programs[key]
    qi, vi, wrapped = np.asarray(q_idx), np.asarray(v_idx), np.asarray(angles)

    def residuals(flat, inverse_scale, x, u, h):
        Theta, potential, F, B = parts(flat, jnp)

        def field(s, tau):
            q, v = s[qi], s[vi]
            phi, dphi = (a[0] for a in parts.basis(q[None], jnp))
            M = jnp.einsum("k,kij->ij", phi, Theta)
            dM = jnp.einsum("kj,kil->jil", dphi, Theta)  # dM/dq_j
            rhs = (-jnp.einsum("jil,j,l->i", dM, v, v) + 0.5 * jnp.einsum("i,jil,l->j", v, dM, v)
                   - dphi.T @ potential - F @ v + B @ tau)  # fmt: skip
            return jnp.zeros_like(s).at[qi].set(v).at[vi].set(jnp.linalg.solve(M, rhs))

        predicted = jax.vmap(lambda x0, uu, hh: rk4_rollout(field, x0, uu, hh))(x[:, 0], u, h)[:, 1:]
        error = predicted - x[:, 1:]
        error = jnp.where(wrapped, jnp.mod(error + jnp.pi, 2 * jnp.pi) - jnp.pi, error)
        return (error * inverse_scale).reshape(-1)

    # The segments are arguments, not constants of the program: no data folded into it, and the
    # same program for another recording of the same shapes.
    program = jax.jit(lambda flat, *args: (residuals(flat, *args), jax.jacfwd(residuals)(flat, *args)))
    while len(_refine_programs) >= REFINE_PROGRAMS_KEPT:
        _refine_programs.pop(next(iter(_refine_programs)))
    _refine_programs[key] = program
    return program


def _simulation_refined(theta: np.ndarray, parts: _Parts, model: PHNN, x, h, u) -> np.ndarray | None:
    """``theta`` refined by Levenberg-Marquardt on the simulation error of the segments: each
    segment simulated by RK4 with the basis's Lagrange equations from its first measured sample,
    driven by its inputs, against the measured samples (standardised; angles' differences
    wrapped). The integrated equations are exact in what they are fitted on, but their terms hold
    the velocities' noise (the momenta at a segment's ends, the kinetic term's v^2), which biases
    them; the simulation error has the noise in each segment's start alone. On the arm of
    tests/test_linkages.py the basis's rollouts went from 2.55 to 0.93 times the true model's
    error (benchmarks/README.md, "Linkages"). None where it does not lower the error."""
    from ._linear import levenberg_marquardt

    config = model.config
    keep = np.unique(np.linspace(0, len(x) - 1, min(len(x), REFINE_SEGMENTS)).round().astype(int))
    dtype = np.asarray(model.hamiltonian_net.layers[-1].weight).dtype
    data = tuple(_device(a[keep], dtype) for a in (x, u, h))
    n = x.shape[-1]
    scale = np.ones(n) if model.units is None else np.asarray(model.units.scale, np.float64)
    angles = tuple(i in config.angles for i in range(n))
    program = _refine_program(parts, tuple(config.positions), tuple(config.momenta), angles)
    inverse_scale = _device(1.0 / scale, dtype)
    return levenberg_marquardt(
        lambda flat: program(_device(flat, dtype), inverse_scale, *data), theta, dtype, REFINE_STEPS
    )


def _penultimate(net: eqx.nn.MLP, inputs):
    """The features the last layer of ``net`` maps: out = W f + b."""
    W = net.layers[-1].weight

    def first(w):
        return jnp.atleast_1d(eqx.tree_at(lambda n: n.layers[-1].weight, net, w)(inputs))[0]

    return jax.grad(first)(W)[0]


@eqx.filter_jit
def _features(model: PHNN, xs, with_mass: bool):
    """At the states ``xs`` [S, n]: the mass network's features [S, f] (with ``with_mass``), the
    potential network's features' gradients in the positions [S, f, d], and grad_q H at v = 0
    (what the model's potential has besides the network: its quadratic) [S, d]."""
    config = model.config
    q_idx, v_idx = np.asarray(config.positions), np.asarray(config.momenta)

    def one(x):
        def features(y):
            return _penultimate(model.hamiltonian_net, model.network_inputs(y, config.positions))

        jac = jax.jacfwd(features)(x)[:, q_idx]
        rest = jax.grad(model.hamiltonian)(x.at[v_idx].set(0.0))[q_idx]
        mass = (
            _penultimate(model.mass_net, model.network_inputs(x, config.positions))
            if with_mass and model.mass_net is not None
            else jnp.zeros((0,), x.dtype)
        )
        return mass, jac, rest

    return jax.vmap(one)(xs)


POTENTIAL_ITERATIONS = 1500  # L-BFGS iterations of the potential's fit to the basis's
POTENTIAL_SAMPLES = 1024  # configurations at most (evenly spaced) it is fitted at


def _fitted_potential(model: PHNN, xs: np.ndarray, grad: np.ndarray, inverse_mass: np.ndarray) -> PHNN:
    """``model`` with every layer of its potential's network fitted to the basis's V (grad V
    [S, d] at the states ``xs``, in the data's units) by L-BFGS from the last layer's least
    squares, on the accelerations M^-1 grad V they give (``inverse_mass`` [S, d, d], the fitted
    M's): with the hidden layers as drawn, the arm's accelerations of gravity were 0.9% off the
    basis's, its rollouts 2.7 times the basis's error (benchmarks/README.md, "Linkages"). In
    float64 whatever the model's dtype (in float32 its line searches stalled short: rollouts 2.2
    against 1.9 times the true model's, the mean of three seeds), then rounded back."""
    keep = np.unique(np.linspace(0, len(xs) - 1, min(len(xs), POTENTIAL_SAMPLES)).round().astype(int))
    dtype = np.asarray(model.hamiltonian_net.layers[-1].weight).dtype
    with jax.enable_x64(True):
        fitted = _potential_fit(
            _cast(model, np.float64), *(jnp.asarray(a[keep], np.float64) for a in (xs, grad, inverse_mass))
        )
    return eqx.tree_at(lambda m: m.hamiltonian_net, model, _cast(fitted.hamiltonian_net, dtype))


def _cast(tree, dtype):
    """``tree`` with its floating-point arrays as ``dtype`` arrays on the device."""
    return jax.tree_util.tree_map(
        lambda a: jax.device_put(np.asarray(a, dtype)) if eqx.is_inexact_array(a) else a, tree
    )


@eqx.filter_jit
def _potential_fit(model: PHNN, xs, grad, inverse_mass):
    q_idx = np.asarray(model.config.positions)
    params, static = eqx.partition(model.hamiltonian_net, eqx.is_inexact_array)
    target = jnp.einsum("sij,sj->si", inverse_mass, grad)
    norm = jnp.mean(jnp.sum(jnp.square(target), -1)) + 1e-12

    def loss(p):
        m = eqx.tree_at(lambda m: m.hamiltonian_net, model, eqx.combine(p, static))
        g = jax.vmap(jax.grad(m._potential))(xs)[:, q_idx]  # noqa: SLF001 - V(q) in the data's units
        return jnp.mean(jnp.sum(jnp.square(jnp.einsum("sij,sj->si", inverse_mass, g) - target), -1)) / norm

    fitted = lbfgs_steps(loss, params, optax.lbfgs().init(params), POTENTIAL_ITERATIONS)[0]
    after = loss(fitted)
    ok = jnp.isfinite(after) & (after < loss(params))  # else the last layer's least squares stands
    fitted = jax.tree_util.tree_map(lambda a, b: jnp.where(ok, a, b), fitted, params)
    return eqx.tree_at(lambda m: m.hamiltonian_net, model, eqx.combine(fitted, static))


def _ridge(X: np.ndarray, Y: np.ndarray, scale: float = 1e-8) -> np.ndarray:
    gram = X.T @ X
    return np.linalg.solve(gram + scale * np.trace(gram) / gram.shape[0] * np.eye(gram.shape[0]), X.T @ Y)


def linkage_start(model: PHNN, windows: Windows) -> PHNN | None:
    """``model`` (a canonical mass) with the networks' last weights zero, as
    :func:`phctl.training.linear_start` prepares it, and M(q), V(q), R's and G's constants
    from the inverse dynamics of ``windows``' samples (module docstring); None where the
    samples are too few or the fitted M is not positive definite over most of the visited
    configurations."""
    model = prepared(model)
    fit = _fit(model, windows)
    if fit is None:
        return None
    Theta, potential, F, B, basis, q = fit
    config = model.config
    d = model.state_dim // 2
    q_idx, v_idx = np.asarray(config.positions), np.asarray(config.momenta)
    unit = _mass_unit(model)
    phi, dphi = basis(q)
    M = np.einsum("sk,kij->sij", phi, Theta) / np.outer(unit, unit) - MASS_EPS * np.eye(d)
    M = 0.5 * (M + np.swapaxes(M, 1, 2))
    eig, vec = np.linalg.eigh(M)
    if np.mean(eig.min(1) > 0) < 0.9:
        return None
    floor = 1e-2 * float(np.median(eig.max(1)))
    M = np.einsum("sij,sj,skj->sik", vec, np.maximum(eig, floor), vec)
    tril = np.tril_indices(d)
    entries = (np.linalg.cholesky(M) - np.eye(d))[:, tril[0], tril[1]]  # [S, d(d+1)/2]
    dtype = np.asarray(model.hamiltonian_net.layers[-1].weight).dtype
    xs = np.zeros((q.shape[0], model.state_dim))
    xs[:, q_idx] = q
    if model.units is not None:
        xs[:, v_idx] = np.asarray(model.units.center, np.float64)[v_idx]
    mass_features, jac, rest = (
        np.asarray(a, np.float64) for a in _features(model, _device(xs, dtype), model.mass_net is not None)
    )
    energy = 1.0 if model.units is None else float(model.units.energy_scale)
    target = (np.einsum("skd,k->sd", dphi, potential) - rest) / energy  # [S, d]: grad of the network's part of V
    put = functools.partial(_device, dtype=dtype)
    if model.potential_weight is not None:  # V's harmonics are the basis's: its V goes in exactly
        g = np.moveaxis(dphi[:, 1:], 1, 2).reshape(-1, len(basis) - 1)
        out = eqx.tree_at(lambda m: m.potential_weight, model, put(_ridge(g, target.reshape(-1))))
    else:
        w = _ridge(np.moveaxis(jac, 1, 2).reshape(-1, jac.shape[1]), target.reshape(-1))
        out = eqx.tree_at(lambda m: m.hamiltonian_net.layers[-1].weight, model, put(w[None, :]))
        inverse = np.linalg.inv(M * np.outer(unit, unit))
        out = _fitted_potential(out, xs, np.einsum("skd,k->sd", dphi, potential), inverse)
    if out.mass_net is not None:
        X = np.concatenate([mass_features, np.ones((len(q), 1))], 1)
        Wb = _ridge(X, entries)
        out = eqx.tree_at(lambda m: (m.mass_net.layers[-1].weight, m.mass_net.layers[-1].bias), out,
                          (put(Wb[:-1].T), put(Wb[-1])))  # fmt: skip
    elif out.mass_param is not None:
        out = eqx.tree_at(lambda m: m.mass_param, out, put(entries.mean(0)))
    return _with_friction_and_inputs(out, F, B, unit, put)


def _with_friction_and_inputs(model: PHNN, F: np.ndarray, B: np.ndarray | None, unit: np.ndarray, put) -> PHNN:
    """R's constant from F (torques F v; R = M0^-1 F M0^-1 on the momenta, PSD) and G's from B
    (torques B u; G = M0^-1 B), in the networks' standardised units."""
    config, units = model.config, model.units
    n, m = model.state_dim, model.control_dim
    v_idx = list(config.momenta)
    scale = np.ones(n) if units is None else np.asarray(units.scale, np.float64)
    ts_es = 1.0 if units is None else float(units.time_scale) * float(units.energy_scale)
    if model.dissipation_net is not None or model.dissipation_param is not None:
        eig, vec = np.linalg.eigh(0.5 * (F + F.T))
        F = (vec * np.maximum(eig, 0.0)) @ vec.T
        sv = scale[v_idx] * unit**2
        target = ts_es * F / np.outer(sv, sv)  # L L^T on the momenta, standardised
        if config.dissipation_diagonal:
            L = np.diag(np.sqrt(np.maximum(np.diag(target), 0.0)))
        else:
            L = np.linalg.cholesky(target + 1e-12 * max(np.trace(target), 1e-300) * np.eye(len(v_idx)))
        rows, cols = config.dissipation_entries()
        values = np.array(
            [L[v_idx.index(r), v_idx.index(c)] if r in v_idx and c in v_idx else 0.0 for r, c in zip(rows, cols)]
        )
        if model.dissipation_net is not None:
            model = eqx.tree_at(lambda mo: mo.dissipation_net.layers[-1].bias, model, put(values))
        else:
            model = eqx.tree_at(lambda mo: mo.dissipation_param, model, put(values))
    if B is not None and m and (model.input_net is not None or model.input_param is not None):
        g = np.zeros((n, m))
        control = np.ones(m) if units is None else np.asarray(units.control_scale, np.float64)
        time = 1.0 if units is None else float(units.time_scale)
        g[v_idx] = (B / unit[:, None] ** 2) * time * control[None, :] / scale[v_idx][:, None]
        if model.input_net is not None:
            model = eqx.tree_at(lambda mo: mo.input_net.layers[-1].bias, model, put(g.reshape(-1)))
        else:
            model = eqx.tree_at(lambda mo: mo.input_param, model, put(g))
    return model


@eqx.filter_jit
def _encoder_features(model: PHNN, y, u):
    """The hidden start's encoder inputs of each window's first samples ``y`` [W, k, n] and inputs ``u``."""
    return jax.vmap(model.encoder_features)(y, u)


def difference_velocities(states: np.ndarray, steps: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """Velocities [N, T+1, d] of the positions ``states`` [N, T+1, d] by central differences
    over ``steps`` [N, T] (one-sided at each end of a trajectory), the differences of the
    ``angles`` [d] (a mask) wrapped to (-pi, pi]. A trajectory ends before its first step of 0
    (padding, as :meth:`phctl.data.Trajectories.step_sizes` gives it): its last sample takes
    the one-sided difference of its own last step, the padding's velocities are 0, and so are
    a trajectory's of one sample."""
    dq = np.diff(states, axis=1)
    dq = np.where(angles, np.mod(dq + np.pi, 2 * np.pi) - np.pi, dq)
    h = np.where(steps > 0, steps, 1.0)[..., None]  # a padding's steps of 0 divide nothing
    v = np.empty_like(states)
    v[:, 0] = dq[:, 0] / h[:, 0]
    v[:, 1:-1] = (dq[:, :-1] + dq[:, 1:]) / (h[:, :-1] + h[:, 1:])
    lengths = np.cumprod(steps > 0, axis=1).sum(1) + 1  # samples before the padding
    rows = np.flatnonzero(lengths >= 2)
    v[rows, lengths[rows] - 1] = dq[rows, lengths[rows] - 2] / h[rows, lengths[rows] - 2]
    v[np.arange(states.shape[1])[None, :] >= np.where(lengths >= 2, lengths, 0)[:, None]] = 0.0
    return v


def hidden_velocities_start(model: PHNN, windows: Windows) -> PHNN | None:
    """:func:`linkage_start` for a linkage whose data hold the positions alone (``--velocities
    --hidden d``): the inverse dynamics of ``windows`` with the velocities taken from central
    differences of the measured positions, and the encoder's linear map and constant fitted by
    least squares to the differences' velocity at each window's first sample (docs/hidden.md,
    "Velocities"); each trajectory is differenced over its own samples, not its padding. None
    where :func:`linkage_start` gives none."""
    config = model.config
    d = config.measured_dim
    states, steps = np.asarray(windows.states, np.float64), np.asarray(windows.steps, np.float64)
    angles = np.asarray([i in config.angles for i in range(d)])
    v = difference_velocities(states, steps, angles)
    dtype = windows.states.dtype
    weights = None if windows.weights is None else jnp.concatenate([windows.weights, windows.weights], -1)
    measured = dataclasses.replace(windows, states=_device(np.concatenate([states, v], -1), dtype), weights=weights)
    started = linkage_start(model, measured)
    if started is None:
        return None
    k = config.hidden_samples
    rows, first = (np.asarray(a) for a in np.asarray(windows.starts).T)
    idx = first[:, None] + np.arange(k)
    y = _device(states[rows[:, None], idx], dtype)
    u = _device(np.asarray(windows.controls)[rows[:, None], idx[:, :-1]], dtype)
    features = np.asarray(_encoder_features(started, y, u), np.float64)
    target = v[rows, first]
    if started.units is not None:  # the encoder's output is standardised (PHNN.encode_hidden)
        target = (target - np.asarray(started.units.center)[d:]) / np.asarray(started.units.scale)[d:]
    Wb = _ridge(np.concatenate([features, np.ones((len(features), 1))], 1), target)
    put = functools.partial(_device, dtype=dtype)
    return eqx.tree_at(
        lambda m: (m.encoder_weight, m.encoder_net.layers[-1].bias), started, (put(Wb[:-1].T), put(Wb[-1]))
    )

"""A quadratic PHNN started at the data's best linear port-Hamiltonian model (docs/quadratic.md).

With ``PHNNConfig.quadratic``, H = (z - c)^T L L^T (z - c) / 2 + MLP(z). Before Adam, the
networks' last layers are set so that the MLP part of H is zero and R, G (and a general J)
are constant, and Levenberg-Marquardt (SciPy's, MINPACK's) fits L, c, R's, G's and a general
J's constants and the masses on
the residual of 16-step rollouts over windows of the training data: the best linear
port-Hamiltonian model in the model's own class, found by a second-order method instead of by
Adam on minibatches. Linear and near-linear parts are then right from the start, and the
networks learn only what is not linear.

Levenberg-Marquardt runs on the host; the residuals and their Jacobian are one compiled
program (:func:`_residuals_and_jacobian`), called once per step. Traced whole in JAX
(optimistix's, before 2026-12-21), the solver's loops made the cold start's largest program
(benchmarks/README.md, "What the linear start costs").
"""

from __future__ import annotations

import dataclasses

import equinox as eqx
import jax
import jax.flatten_util
import jax.numpy as jnp
import numpy as np

from .._runtime.stored import stored
from ..integrate import rk4_rollout
from ..models import OVERFLOW_LEVEL, OVERFLOW_QUANTILES, OVERFLOW_WIDTH, PHNN
from ._hidden import window_start
from ._losses import multi_step_errors
from ._windows import Windows

LINEAR_HORIZON = 16  # the windows' length, where the trajectories allow
LINEAR_RESIDUALS = 16384  # windows times horizon at most (evenly spaced windows)
LINEAR_STEPS = 100  # Levenberg-Marquardt steps at most
# A model with hidden coordinates fits its start on windows of its training horizon, first on
# their first HIDDEN_START_HORIZON transitions where they are longer (benchmarks/README.md,
# "The hidden start on shorter windows first").
HIDDEN_START_HORIZON = 64


class _Constant(eqx.Module):
    """A network whose last weights are zero, as what it then is: its last bias, whatever its input."""

    value: jax.Array

    def __call__(self, _):
        return self.value


_NETWORKS = (
    "hamiltonian_net",
    "kinetic_net",
    "dissipation_net",
    "input_net",
    "mass_net",
    "structure_net",
    "encoder_net",
)


def _networks(model: PHNN) -> list:
    return [net for net in (getattr(model, name) for name in _NETWORKS) if net is not None]


def _as_constants(model: PHNN, keep: bool = False) -> PHNN:
    """``model`` (its last weights zero, :func:`_last_weights`) with each network replaced by its
    constant output: the same vector field, with no network to differentiate through, which
    makes the least-squares program several times smaller to compile. With ``keep``, a
    canonical mass's M(q) and V(q) stay networks (:func:`phctl.training.linkage_start` sets
    their last layers)."""
    kept = ("mass_net", "hamiltonian_net") if keep and model.config.canonical_mass else ()
    names = [name for name in _NETWORKS if name not in kept]

    def replaced(m: PHNN) -> list:
        return [net for net in (getattr(m, name) for name in names) if net is not None]

    constants = [
        _Constant(net.layers[-1].bias.reshape(() if net.out_size == "scalar" else -1)) for net in replaced(model)
    ]
    return eqx.tree_at(replaced, model, constants)


def _bias(net):
    return net.value if isinstance(net, _Constant) else net.layers[-1].bias


def _free(model: PHNN) -> list:
    """The leaves Levenberg-Marquardt fits: the quadratic, the masses, R's constants (and its
    Coulomb term's), G's constants and,
    with hidden coordinates, the encoder's linear map and constant (of ``model`` or of its
    :func:`_as_constants`, in the same order)."""
    leaves = [model.quadratic_factor, model.quadratic_center, model.log_mass, model.mass_param]
    if model.mass_net is not None:  # M(q) starts as the best constant M
        leaves.append(_bias(model.mass_net))
    if model.structure_net is not None:  # a general J(x) starts as the best constant skew J
        leaves.append(_bias(model.structure_net))
    if model.dissipation_net is not None:
        leaves.append(_bias(model.dissipation_net))
    leaves.append(model.dissipation_param)
    leaves.append(model.friction_param)  # friction coulomb: its mu and delta, with R's constants
    if model.input_net is not None:
        leaves.append(_bias(model.input_net))
    leaves.append(model.input_param)
    leaves.append(model.overflow_param)  # placed by start_overflow: its shares, level and width with the rest
    if model.encoder_net is not None:  # hidden coordinates: their start, linear in the first samples
        leaves += [model.encoder_weight, _bias(model.encoder_net)]
    return [leaf for leaf in leaves if leaf is not None]


def _last_weights(model: PHNN) -> list:
    """The networks' last weights, and H's last biases: zero, they make the MLP part of H zero
    and R and G constant."""
    leaves = []
    for net in (model.hamiltonian_net, model.kinetic_net):
        if net is not None:
            leaves += [net.layers[-1].weight, net.layers[-1].bias]
    for net in (model.dissipation_net, model.input_net, model.mass_net, model.structure_net, model.encoder_net):
        if net is not None:
            leaves.append(net.layers[-1].weight)
    return leaves


def prepared(model: PHNN) -> PHNN:
    """``model`` with the MLP part of H zero and R and G constant (:func:`_last_weights` zero),
    the zeros made on the host (no program): the model :func:`linear_start` fits."""
    zeros = [jax.device_put(np.zeros(w.shape, w.dtype)) for w in _last_weights(model)]
    return eqx.tree_at(_last_weights, model, zeros)


@eqx.filter_jit
def _residuals(flat, model: PHNN, windows: Windows, within=None):
    """:func:`_residuals_and_jacobian`'s residuals alone, a canonical mass's M(q) and V(q) kept networks."""
    linear = _as_constants(model, keep=True)
    batch = windows.draw(jnp.arange(windows.count))
    _, unflatten = jax.flatten_util.ravel_pytree(_free(linear))
    part = eqx.tree_at(_free, linear, unflatten(flat.astype(batch[2].dtype)))
    whole = part if within is None else within.with_part(part)
    return multi_step_errors(whole, *batch).reshape(-1)


@stored
def _residuals_and_jacobian(flat, model: PHNN, windows: Windows, within=None):
    """The standardised residuals [W K n] of the RK4 rollouts of ``windows`` by ``model`` (as
    :func:`prepared` makes it) with its :func:`_free` leaves set from ``flat``, and their
    Jacobian [W K n, len(flat)] (forward mode: a few dozen parameters against thousands of
    residuals). With ``within`` (an :class:`phctl.training.Assembly`), the rollouts are the
    assembly's with ``model`` as its part."""
    linear = _as_constants(model)
    batch = windows.draw(jnp.arange(windows.count))  # (x0, u, xs, dts), and weights with a mask
    dtype = batch[2].dtype
    _, unflatten = jax.flatten_util.ravel_pytree(_free(linear))

    def residuals(f):
        part = eqx.tree_at(_free, linear, unflatten(f))
        whole = part if within is None else within.with_part(part)
        return multi_step_errors(whole, *batch).reshape(-1)

    r, tangent = jax.linearize(residuals, flat.astype(dtype))
    return r, jax.vmap(tangent, out_axes=1)(jnp.eye(flat.shape[0], dtype=dtype))


def _linkage_started(model: PHNN, windows: Windows) -> PHNN | None:
    """``model`` with :func:`linkage_start`'s M(q), V(q), R and G (with hidden velocities,
    :func:`hidden_velocities_start`'s, and its encoder), if its rollouts' residual is lower than
    ``model``'s (and finite); else None."""
    from ._linkage_start import hidden_velocities_start, linkage_start  # which import prepared from here

    started = hidden_velocities_start(model, windows) if model.hidden else linkage_start(model, windows)
    if started is None:
        return None
    return started if _lower_residual(model, started, windows) is started else None


def linear_start(model: PHNN, windows: Windows, *, steps: int = LINEAR_STEPS, within=None) -> PHNN:
    """``model`` (with ``config.quadratic``) with the MLP part of H zero and R and G constant
    (:func:`_last_weights`), and its quadratic, masses and constants fitted by
    Levenberg-Marquardt on the standardised residual of the RK4 rollouts of ``windows``, kept
    only if that lowers the residual and stays finite. Over windows, not single transitions:
    noisy states bias a one-step fit (the inputs carry the noise too: errors in variables),
    while over K steps the model must follow the recorded motion, which the noise does not. On
    the host, with one compiled program (:func:`_residuals_and_jacobian`) for every step and
    every seed. With ``within`` (an :class:`phctl.training.Assembly` holding ``model`` as its
    part), the windows are the assembly's, and the residual is the assembly's rollout with the
    rest of it frozen: the part's best linear model given the other parts and C.

    A linkage (``--mass constant|configuration``, driven or with every position an angle, not
    within an assembly; with its velocities hidden, from the angles' central differences:
    :func:`hidden_velocities_start`) starts instead from :func:`phctl.training.linkage_start`,
    M(q) and V(q) from its inverse dynamics, where that lowers the rollouts' residual below the prepared model's; else from
    Levenberg-Marquardt over its constants, as before. With a constant mass both run, and the
    one whose rollouts' residual is lower is kept (on the arm the constants' fit won, 0.18 rad
    against 0.27, benchmarks/README.md "Linkages").

    With hidden coordinates and windows longer than HIDDEN_START_HORIZON, the constants are
    fitted on the windows' first HIDDEN_START_HORIZON transitions first, then on the whole
    windows from there."""
    model = prepared(model)
    # Unforced data take it only where every position is an angle (V's harmonics, the basis's own
    # functions): the real double pendulum's 0.1 s rollouts 0.024-0.026 rad against 0.13-0.27 from
    # the constants' start (three seeds), where two masses on springs (positions, a polynomial
    # basis) trained 3x worse from it (benchmarks/README.md, "The linkage start on unforced
    # angles, and the gaps").
    if model.overflow_param is not None:  # fitted without the gate, which is then placed and fitted
        started = linear_start(eqx.tree_at(_overflow, model, None), windows, steps=steps, within=within)
        return start_overflow(started, windows, steps=steps, within=within)
    config = model.config
    started = None
    if config.canonical_mass and within is None and (config.control_dim or config.potential_harmonics):
        started = _linkage_started(model, windows)
        if started is not None and config.mass == "configuration":
            return started  # Levenberg-Marquardt after it: 2.5x the train time, no better (benchmarks)
    if model.hidden and within is None and windows.horizon > HIDDEN_START_HORIZON:
        # On the cascaded tanks' 128-step windows MINPACK stopped, at its 100 evaluations, at a
        # start whose hidden coordinate mixed the two levels for two seeds of seven (the
        # gate's fit then misplaced, 4.0x and 9.2x the true model's error); on their first 64
        # steps it reached one start from each seed tried (0-2), and from there the 128 steps'
        # fit too (seeds 1 and 2).
        model = _constants_fitted(
            model, dataclasses.replace(windows, horizon=HIDDEN_START_HORIZON), steps=steps, within=within
        )
    # A constant mass: the inverse-dynamics start and Levenberg-Marquardt over the constants
    # from the prepared model each win on some arms; the lower rollout residual is kept.
    fitted = _constants_fitted(model, windows, steps=steps, within=within)
    return fitted if started is None else _lower_residual(fitted, started, windows)


def _overflow(model: PHNN):
    return model.overflow_param


def start_overflow(model: PHNN, windows: Windows, *, steps: int = LINEAR_STEPS, within=None) -> PHNN:
    """``model``, a linear start fitted without its overflow's gate, with the gate placed and
    fitted: for each of OVERFLOW_QUANTILES, the gate at that quantile of the overflowing
    coordinate's values over ``windows`` (recorded, or a hidden coordinate's over the start's
    rollouts), OVERFLOW_WIDTH wide and routing nothing, then a least-squares fit of the gate
    (its level, width and shares) with the constants; the one whose rollouts' residual is lowest
    is kept. A hidden coordinate of a learned J is first turned round where the inputs lower
    it, so that its top is where they fill it (the same outputs: :func:`hidden_changed`).

    Placed at the top of the range and left to Adam, the gate was never reached: on the
    cascaded tanks the trained hidden coordinate stayed below it, and the trained model did no
    better than one without it (benchmarks/README.md, "An overflow gate")."""
    i = model.config.overflow_index
    assert i is not None
    n, measured = model.state_dim, model.measured_dim
    if i >= measured and model.structure_net is not None:
        # The start's G is its constants (its networks' last weights are zero), on the host: the
        # sign of row i, the same in the data's units (positive scales).
        m = model.control_dim
        G = model.input_param if model.input_net is None else np.asarray(_bias(model.input_net)).reshape(n, m)
        if G is not None and float(np.sum(np.asarray(G, np.float64)[i])) < 0:
            std = np.where(np.arange(measured, n) == i, -1.0, 1.0)
            model = hidden_changed(model, std, np.zeros(n - measured))
    if i >= measured:
        values = np.asarray(_hidden_values(model, windows), np.float64)[..., i - measured]
    else:
        values = np.asarray(windows.draw(jnp.arange(windows.count))[2], np.float64)[..., i]
    values = values[np.isfinite(values)]
    center, scale = _center(model)[i], (1.0 if model.units is None else float(model.units.scale[i]))
    levels = np.quantile((values - center) / scale, OVERFLOW_QUANTILES) if values.size else [OVERFLOW_LEVEL]
    dtype = np.asarray(model.J).dtype
    best, lowest = None, np.inf
    for level in levels:
        gate = np.concatenate([np.zeros(n), [level, np.log(1.0 / OVERFLOW_WIDTH)]]).astype(dtype)
        placed = eqx.tree_at(_overflow, model, jax.device_put(gate), is_leaf=lambda x: x is None)
        # SciPy's trust-region reflective method: MINPACK's took no step from any placed gate on
        # the cascaded tanks (seed 1), where this one reached the same gate from three of four.
        fitted = _constants_fitted(placed, windows, steps=steps, within=within, method="trf")
        residual = float(np.sum(np.asarray(_residuals(_flat_free(fitted), fitted, windows, within), np.float64) ** 2))
        if best is None or residual < lowest:  # a residual that is not finite is never below
            best, lowest = fitted, residual
    assert best is not None
    return best


def _center(model: PHNN) -> np.ndarray:
    return np.zeros(model.state_dim) if model.units is None else np.asarray(model.units.center, np.float64)


def _lower_residual(a: PHNN, b: PHNN, windows: Windows) -> PHNN:
    """Of two models of one config, the one whose rollouts of ``windows`` have the lower residual
    (``a`` on a tie, or where ``b``'s is not finite)."""
    ra, rb = (float(np.sum(np.asarray(_residuals(_flat_free(m), m, windows), np.float64) ** 2)) for m in (a, b))
    return b if np.isfinite(rb) and rb < ra else a


def _flat_free(model: PHNN) -> np.ndarray:
    """The :func:`_free` leaves of ``model`` as one flat host array."""
    return np.concatenate([np.ravel(np.asarray(leaf)) for leaf in _free(model)])


def _constants_fitted(model: PHNN, windows: Windows, *, steps: int, within, method: str | None = None) -> PHNN:
    """:func:`linear_start`'s Levenberg-Marquardt over the constants of the prepared ``model``."""
    leaves = _free(model)
    shapes = [np.shape(leaf) for leaf in leaves]
    start = np.concatenate([np.ravel(np.asarray(leaf, np.float64)) for leaf in leaves])
    dtype = np.asarray(leaves[0]).dtype
    fitted = levenberg_marquardt(
        lambda flat: _residuals_and_jacobian(flat.astype(dtype), model, windows, within), start, dtype, steps, method
    )
    if fitted is None:
        return model
    offsets = np.cumsum([0] + [int(np.prod(shape)) for shape in shapes])
    values = [
        jax.device_put(fitted[a:b].reshape(shape).astype(dtype)) for a, b, shape in zip(offsets, offsets[1:], shapes)
    ]
    fitted_model = eqx.tree_at(_free, model, values)
    if within is None and fitted_model.hidden and fitted_model.structure_net is not None:
        return standardise_hidden(fitted_model, windows)
    return fitted_model


def levenberg_marquardt(
    residuals_and_jacobian, start: np.ndarray, dtype, steps: int, method: str | None = None
) -> np.ndarray | None:
    """SciPy's Levenberg-Marquardt (MINPACK's) from ``start`` on ``residuals_and_jacobian(flat)``
    ((r, dr/dflat), JAX or NumPy arrays; called once per point SciPy asks for), at most ``steps``
    evaluations: the fitted parameters, or None where the start's residual is not finite or the
    fit did not lower it (or left the finite). ``method``: SciPy's ``least_squares`` method
    instead (the overflow gate's fit takes "trf", :func:`start_overflow`)."""
    import scipy.optimize

    last: dict = {}

    def evaluate(flat: np.ndarray):
        key = flat.tobytes()
        if last.get("key") != key:  # SciPy asks for the residuals, then the Jacobian, at one point
            r, jac = (np.asarray(a, np.float64) for a in residuals_and_jacobian(flat))
            finite = bool(np.isfinite(r).all() and np.isfinite(jac).all())
            # A point where the rollouts blow up: a residual so large that the step is rejected.
            r = r if finite else np.full_like(r, 1e150)
            last.update(key=key, finite=finite, r=r, jac=np.where(np.isfinite(jac), jac, 0.0))
        return last["r"], last["jac"]

    before = evaluate(start)[0]
    if not last["finite"]:
        return None
    tolerance = 1e-10 if dtype == np.float64 else 1e-6
    # MINPACK's Levenberg-Marquardt needs at least as many residuals as parameters; the
    # trust-region method takes any.
    method = method or ("lm" if before.size >= start.size else "trf")
    fitted = scipy.optimize.least_squares(
        lambda f: evaluate(f)[0],
        start,
        jac=lambda f: evaluate(f)[1],  # pyright: ignore[reportArgumentType]
        method=method,
        xtol=tolerance,
        ftol=tolerance,
        gtol=tolerance,
        max_nfev=steps,
    ).x
    after = evaluate(fitted)[0]
    if not (last["finite"] and np.sum(after**2) < np.sum(before**2)):
        return None
    return fitted


@eqx.filter_jit
def _hidden_values(model: PHNN, windows: Windows):
    """The hidden coordinates [W, K + 1, h] of the RK4 rollouts of ``windows`` from their encoded starts."""
    x0, u, xs, dts = windows.draw(jnp.arange(windows.count))[:4]

    def one(x, uu, ys, dd):
        return rk4_rollout(model.vector_field, window_start(model, x, uu, ys), uu, dd)[:, model.measured_dim :]

    return jax.vmap(one)(x0, u, xs, dts)


def standardise_hidden(model: PHNN, windows: Windows) -> PHNN:
    """The linear start of a model with hidden coordinates and a learned J, in hidden coordinates
    of mean 0 and standard deviation 1 over the rollouts of ``windows``: the same outputs (a
    hidden coordinate is determined only up to such a change, docs/hidden.md), with the hidden
    coordinates at the scale of the standardised measured ones, which the networks see.

    Least squares leaves a hidden coordinate's offset and scale free, and fixes them only by
    where it started (a scale of about 0.15 on the cascaded tanks). For z = T z' + d (T
    diagonal, 1 and 0 on the measured coordinates) the standardised model's pieces become
    Q' = T Q T and c' = T^-1 (c - d) (H' (z') = H (z)), J' = T^-1 J T^-1, R' = T^-1 R T^-1,
    G' = T^-1 G (dz'/dt = T^-1 dz/dt), and the encoder's map and constant h' = (h - d) / t.
    A linear start only: the networks' last weights are zero, so they are their constants."""
    values = np.asarray(_hidden_values(model, windows), np.float64).reshape(-1, model.hidden)
    mean, std = values.mean(0), values.std(0)
    if not (np.all(np.isfinite(mean)) and np.all(np.isfinite(std)) and np.all(std > 0)):
        return model
    return hidden_changed(model, std, mean)


def hidden_changed(model: PHNN, std: np.ndarray, mean: np.ndarray) -> PHNN:
    """The linear start ``model`` (a learned J) in hidden coordinates z' = (z - mean) / std
    (per hidden coordinate; a negative std also turns one round): the same outputs, as
    :func:`standardise_hidden` derives."""
    n, measured = model.state_dim, model.measured_dim
    t = np.concatenate([np.ones(measured), std])
    d = np.concatenate([np.zeros(measured), mean])

    def cast(value, like):
        return jax.device_put(np.asarray(value).astype(np.asarray(like).dtype))

    assert model.structure_net is not None
    assert model.encoder_net is not None
    assert model.encoder_weight is not None
    leaves, new = [], []
    if model.quadratic_factor is not None and model.quadratic_center is not None:
        L, c = np.asarray(model.quadratic_factor, np.float64), np.asarray(model.quadratic_center, np.float64)
        leaves += [lambda m: m.quadratic_factor, lambda m: m.quadratic_center]
        new += [cast(t[:, None] * L, L), cast((c - d) / t, c)]
    rows, cols = np.triu_indices(n, 1)  # S's strictly upper entries
    bias = np.asarray(model.structure_net.layers[-1].bias, np.float64)
    leaves.append(lambda m: m.structure_net.layers[-1].bias)
    new.append(cast(bias / (t[rows] * t[cols]), bias))
    rows, cols = model.config.dissipation_entries()  # L of R = L L^T: R' = (T^-1 L)(T^-1 L)^T
    if model.dissipation_net is not None:
        bias = np.asarray(model.dissipation_net.layers[-1].bias, np.float64)
        leaves.append(lambda m: m.dissipation_net.layers[-1].bias)
        new.append(cast(bias / t[rows], bias))
    if model.dissipation_param is not None:
        param = np.asarray(model.dissipation_param, np.float64)
        leaves.append(lambda m: m.dissipation_param)
        new.append(cast(param / t[rows], param))
    m_in = model.control_dim
    if model.input_net is not None:
        bias = np.asarray(model.input_net.layers[-1].bias, np.float64)
        leaves.append(lambda m: m.input_net.layers[-1].bias)
        new.append(cast((bias.reshape(n, m_in) / t[:, None]).reshape(-1), bias))
    if model.input_param is not None:
        param = np.asarray(model.input_param, np.float64)
        leaves.append(lambda m: m.input_param)
        new.append(cast(param / t[:, None], param))
    i = model.config.overflow_index
    if model.overflow_param is not None and i is not None:  # the gate in z': level' = (level - d) / t, k' = k t
        if t[i] < 0:
            raise ValueError(
                "a placed overflow gate keeps its orientation: turn the coordinate round before placing it"
            )
        gate = np.asarray(model.overflow_param, np.float64)
        shares = gate[:n] * t[i] / t  # G' = T^-1 G: the share of row j becomes a_j t_i / t_j
        placed = np.concatenate([shares, [(gate[n] - d[i]) / t[i], gate[n + 1] + np.log(t[i])]])
        leaves.append(_overflow)
        new.append(cast(placed, gate))
    weight = np.asarray(model.encoder_weight, np.float64)
    bias = np.asarray(model.encoder_net.layers[-1].bias, np.float64)
    leaves += [lambda m: m.encoder_weight, lambda m: m.encoder_net.layers[-1].bias]
    new += [cast(weight / std[:, None], weight), cast((bias - mean) / std, bias)]
    for where, value in zip(leaves, new):
        model = eqx.tree_at(where, model, value)
    return model

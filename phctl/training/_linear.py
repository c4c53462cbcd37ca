"""A quadratic PHNN started at the data's best linear port-Hamiltonian model (docs/quadratic.md).

With ``PHNNConfig.quadratic``, H = (z - c)^T L L^T (z - c) / 2 + MLP(z). Before Adam, the
networks' last layers are set so that the MLP part of H is zero and R and G are constant, and
Levenberg-Marquardt (optimistix's) fits L, c, R's and G's constants and the masses on the
residual of 16-step rollouts over windows of the training data: the best linear
port-Hamiltonian model in the model's own class, found by a second-order method instead of by
Adam on minibatches. Linear and near-linear parts are then right from the start, and the
networks learn only what is not linear.
"""

from __future__ import annotations

import equinox as eqx
import jax
import jax.numpy as jnp

from ..models import PHNN
from ._losses import multi_step_errors
from ._windows import Windows

LINEAR_HORIZON = 16  # the windows' length, where the trajectories allow
LINEAR_RESIDUALS = 16384  # windows times horizon at most (evenly spaced windows)
LINEAR_STEPS = 100  # Levenberg-Marquardt steps at most


class _Constant(eqx.Module):
    """A network whose last weights are zero, as what it then is: its last bias, whatever its input."""

    value: jax.Array

    def __call__(self, _):
        return self.value


def _networks(model: PHNN) -> list:
    return [
        net
        for net in (model.hamiltonian_net, model.kinetic_net, model.dissipation_net, model.input_net)
        if net is not None
    ]


def _as_constants(model: PHNN) -> PHNN:
    """``model`` (its last weights zero, :func:`_last_weights`) with each network replaced by its
    constant output: the same vector field, with no network to differentiate through, which
    makes the least-squares program several times smaller to compile."""
    constants = [
        _Constant(net.layers[-1].bias.reshape(() if net.out_size == "scalar" else -1)) for net in _networks(model)
    ]
    return eqx.tree_at(_networks, model, constants)


def _bias(net):
    return net.value if isinstance(net, _Constant) else net.layers[-1].bias


def _free(model: PHNN) -> list:
    """The leaves Levenberg-Marquardt fits: the quadratic, the masses, and R's and G's constants
    (of ``model`` or of its :func:`_as_constants`, in the same order)."""
    leaves = [model.quadratic_factor, model.quadratic_center, model.log_mass]
    if model.dissipation_net is not None:
        leaves.append(_bias(model.dissipation_net))
    leaves.append(model.dissipation_param)
    if model.input_net is not None:
        leaves.append(_bias(model.input_net))
    leaves.append(model.input_param)
    return [leaf for leaf in leaves if leaf is not None]


def _last_weights(model: PHNN) -> list:
    """The networks' last weights, and H's last biases: zero, they make the MLP part of H zero
    and R and G constant."""
    leaves = []
    for net in (model.hamiltonian_net, model.kinetic_net):
        if net is not None:
            leaves += [net.layers[-1].weight, net.layers[-1].bias]
    for net in (model.dissipation_net, model.input_net):
        if net is not None:
            leaves.append(net.layers[-1].weight)
    return leaves


def linear_start(model: PHNN, windows: Windows, *, steps: int = LINEAR_STEPS) -> PHNN:
    """``model`` (with ``config.quadratic``) with the MLP part of H zero and R and G constant
    (:func:`_last_weights`), and its quadratic, masses and constants fitted by Levenberg-Marquardt
    on the standardised residual of the RK4 rollouts of ``windows``, kept only if that lowers the
    residual and stays finite. Over windows, not single transitions: noisy states bias a one-step
    fit (the inputs carry the noise too: errors in variables), while over K steps the model must
    follow the recorded motion, which the noise does not. Traceable:
    :func:`phctl.training.init_model` runs it inside its one program."""
    import optimistix as optx  # only a quadratic model needs it

    model = eqx.tree_at(_last_weights, model, replace_fn=jnp.zeros_like)
    linear = _as_constants(model)
    spec = jax.tree_util.tree_map(lambda _: False, linear)
    spec = eqx.tree_at(_free, spec, replace=[True] * len(_free(linear)))
    params, static = eqx.partition(linear, spec)
    x0, u, xs, dts = windows.draw(jnp.arange(windows.count))

    def residuals(p, _):
        return multi_step_errors(eqx.combine(p, static), x0, u, xs, dts).reshape(-1)

    tolerance = 1e-10 if xs.dtype == jnp.float64 else 1e-6
    solver = optx.LevenbergMarquardt(rtol=tolerance, atol=tolerance)
    fitted = optx.least_squares(residuals, solver, params, max_steps=steps, throw=False).value
    before, after = (jnp.sum(residuals(p, None) ** 2) for p in (params, fitted))
    better = jnp.isfinite(after) & (after < before)
    params = jax.tree_util.tree_map(lambda a, b: jnp.where(better, a, b), fitted, params)
    return eqx.tree_at(_free, model, _free(eqx.combine(params, static)))

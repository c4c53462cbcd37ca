"""Control through a learned port-Hamiltonian model: receding-horizon MPC and damping injection.

Both take and return arrays and modules; the closed loop against a plant is
:func:`closed_loop`, which the ``phctl control`` workflow drives.

**MPC.** At each sample, the input sequence over the next ``horizon`` samples minimises

    sum_k (x_k - x*)^T Q (x_k - x*) + r |u_k|^2,   k = 1..horizon,

through the model's differentiable RK4 rollout, by ``iterations`` of optax's Adam (or L-BFGS,
whose line search takes longer to compile), from the last plan shifted by one sample. With a bound, ``u = u_max * tanh(v)`` and the optimiser works
on ``v``: every input it returns is within the bound exactly. The first input is applied; the
whole step (the rollout, its gradient, the optimiser's iterations) is one compiled program.

**Damping injection.** ``u = -K y`` with the model's passive output ``y = G(x)^T grad H(x)``:
along the model, dH/dt = -grad H^T R grad H - K |y|^2 <= 0, so the learned energy never rises.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from typing import cast

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import optax
from jaxtyping import Array, Float

from ._runtime.host import to_device
from ._runtime.precision import current_dtype
from .ensemble import Ensemble
from .integrate import rk4_rollout, rk4_step
from .systems.base import AbstractPortHamiltonian


@dataclasses.dataclass(frozen=True)
class Objective:
    """What the controller drives toward: a target state, its weights, and the input's cost and bound.

    ``weights`` (Q's diagonal) is zero on coordinates the target leaves free.
    """

    target: np.ndarray  # [n]
    weights: np.ndarray  # [n], >= 0
    input_weight: float = 1e-3  # r
    u_max: float | None = None  # |u_i| <= u_max, every input
    active: np.ndarray | None = None  # [m] 0/1: the inputs the controller drives (None: all); the rest stay 0

    def cost(self, states: np.ndarray, inputs: np.ndarray) -> float:
        """The closed loop's cost: the MPC stage cost summed over the run (states t = 1..T)."""
        e = np.asarray(states)[..., 1:, :] - self.target
        return float(np.sum(self.weights * e**2) + self.input_weight * np.sum(np.asarray(inputs) ** 2))


class StageCost(eqx.Module):
    """:class:`Objective` on the device, in the compute dtype; the bound is part of the program."""

    target: Float[Array, " n"]
    weights: Float[Array, " n"]
    input_weight: Float[Array, ""]
    active: Float[Array, " m"]
    u_max: float | None = eqx.field(static=True)

    @classmethod
    def of(cls, objective: Objective, dtype, control_dim: int) -> StageCost:
        def put(a):
            return to_device(a, dtype)

        active = np.ones(control_dim) if objective.active is None else objective.active
        return cls(
            put(objective.target), put(objective.weights), put(objective.input_weight), put(active), objective.u_max
        )

    def bounded(self, v):
        """u from the optimiser's variable: u_max tanh(v), within the bound exactly, or v itself;
        zero on the inputs the controller does not drive."""
        return self.active * (v if self.u_max is None else self.u_max * jnp.tanh(v))

    def __call__(self, model, x, v, dt):
        """The MPC cost of the plan ``v`` [H, m] from ``x``, through the model's RK4 rollout."""
        u = self.bounded(v)
        xs = rk4_rollout(model.vector_field, x, u, dt)
        e = xs[1:] - self.target
        return (jnp.sum(self.weights * e**2) + self.input_weight * jnp.sum(u**2)) / v.shape[0]


OPTIMISERS = ("adam", "lbfgs")
ADAM_RATE = 0.1  # Adam's step on the optimiser's variable: tanh's argument when bounded, else the input


@eqx.filter_jit
def mpc_step(model, x, v, dt, stage: StageCost, iterations: int, optimiser: str = "adam"):
    """Plans from each state of ``x`` [N, n], from the plans ``v`` [N, H, m] (warm start), by
    ``iterations`` of Adam or of L-BFGS (optax's, with its line search).

    Returns (the inputs to apply [N, m], the optimised plans [N, H, m], their costs [N]).
    """
    lbfgs = optimiser == "lbfgs"
    transform = optax.lbfgs() if lbfgs else optax.adam(ADAM_RATE)

    def one(x0, v0):
        def loss(p):
            return stage(model, x0, p, dt)

        value_and_grad = optax.value_and_grad_from_state(loss) if lbfgs else None

        def step(carry, _):
            p, state = carry
            if value_and_grad is not None:
                value, grad = value_and_grad(p, state=state)
                updates, state = transform.update(grad, state, p, value=value, grad=grad, value_fn=loss)
            else:
                updates, state = transform.update(jax.grad(loss)(p), state, p)
            return (optax.apply_updates(p, updates), state), None

        # Strongly typed: optax's L-BFGS state starts with weakly typed scalars.
        state = jax.tree_util.tree_map(lambda a: jax.lax.convert_element_type(a, a.dtype), transform.init(v0))
        (p, _), _ = jax.lax.scan(step, (v0, state), None, length=iterations)
        plan = cast(jax.Array, p)
        return stage.bounded(plan[0]), plan, loss(plan)

    return jax.vmap(one)(x, v)


def shift(plans: np.ndarray) -> np.ndarray:
    """Warm start: each plan moved one sample on, its last input repeated."""
    return np.concatenate([plans[:, 1:], plans[:, -1:]], axis=1)


def damping_input(model: AbstractPortHamiltonian | Ensemble, x: Float[Array, " n"], gain, u_max=None, active=None):
    """u = -K y, y = G(x)^T grad H(x) the model's passive output; zero on the inputs not in
    ``active``, and clipped to the bound if any.

    Masking and clipping keep u = -k(y) y with k >= 0 componentwise, so y^T u <= 0 still: the
    model's energy cannot rise.
    """
    u = -gain * model.output(x)
    u = u if active is None else active * u
    return u if u_max is None else jnp.clip(u, -u_max, u_max)


@eqx.filter_jit
def damping_step(model, x, gain, u_max, active):
    return jax.vmap(lambda xi: damping_input(model, xi, gain, u_max, active))(x)


@eqx.filter_jit
def plant_step(plant, x, u, dt):
    """One RK4 step of the plant from each state under the inputs held over the sample."""
    return jax.vmap(lambda xi, ui: rk4_step(plant.vector_field, xi, ui, dt))(x, u)


@dataclasses.dataclass(frozen=True)
class ClosedLoop:
    states: np.ndarray  # [N, T+1, n], the plant's, float64
    inputs: np.ndarray  # [N, T, m], what was applied
    step_seconds: np.ndarray  # [T], the controller's compute time per sample (all N together)


def closed_loop(
    plant: AbstractPortHamiltonian,
    controller: Callable[[np.ndarray, int], np.ndarray],
    x0: np.ndarray,
    steps: int,
    dt: float,
    substeps: int = 1,
) -> ClosedLoop:
    """Run ``controller(x, t) -> u`` [N, m] against the plant for ``steps`` samples of ``dt``.

    The plant is integrated in float64 by RK4 with ``substeps`` steps per sample, the input
    held over the sample (zero-order hold), as ``phctl simulate`` integrates it.
    """
    with jax.enable_x64(True):
        from .simulation import to_float64

        wide = to_float64(plant)
        x = np.asarray(x0, np.float64)
        states, inputs, seconds = [x], [], []
        h = jax.device_put(np.float64(dt / substeps))
        for t in range(steps):
            start = time.perf_counter()
            u = np.asarray(controller(x, t), np.float64)
            seconds.append(time.perf_counter() - start)
            xs = jax.device_put(x)
            for _ in range(substeps):
                xs = plant_step(wide, xs, jax.device_put(u), h)
            x = np.asarray(xs)
            states.append(x)
            inputs.append(u)
    return ClosedLoop(np.stack(states, axis=1), np.stack(inputs, axis=1), np.asarray(seconds))


def mpc_controller(  # noqa: PLR0913 - the model, the objective and the plan's four settings
    model, objective: Objective, dt: float, horizon: int, iterations: int, control_dim: int, optimiser: str = "adam"
):
    """A controller for :func:`closed_loop`: MPC through ``model``, warm-started from the last plan."""
    dtype = current_dtype()
    step, stage = to_device(dt, dtype), StageCost.of(objective, dtype, control_dim)
    plans: list[np.ndarray] = []

    def control(x, t):
        if not plans:
            plans.append(np.zeros((len(x), horizon, control_dim), dtype))
        u, planned, _ = mpc_step(
            model, jax.device_put(_cast(x, dtype)), jax.device_put(plans[-1]), step, stage, iterations, optimiser
        )
        u = np.asarray(jax.block_until_ready(u))
        plans[-1] = shift(np.asarray(planned))
        return u

    return control


def damping_controller(model, gain: float, objective: Objective, control_dim: int):
    """A controller for :func:`closed_loop`: damping injection through ``model``'s passive output."""
    dtype = current_dtype()
    active = to_device(np.ones(control_dim) if objective.active is None else objective.active, dtype)

    def control(x, t):
        u = damping_step(model, jax.device_put(_cast(x, dtype)), gain, objective.u_max, active)
        return np.asarray(jax.block_until_ready(u))

    return control


def energies(model: AbstractPortHamiltonian | Ensemble, states: np.ndarray) -> np.ndarray:
    """H of ``model`` at every state [..., n] (float64 host array)."""
    flat = np.asarray(states).reshape(-1, states.shape[-1])
    dtype = current_dtype()
    return np.asarray(_energies(model, jax.device_put(_cast(flat, dtype))), np.float64).reshape(states.shape[:-1])


def _cast(x, dtype) -> np.ndarray:
    """The plant's float64 states in the compute dtype, quietly: a closed loop that diverges
    past float32's range is reported once, by the caller, not by NumPy's warning on each cast."""
    with np.errstate(over="ignore", invalid="ignore"):
        return np.asarray(x, dtype)


@eqx.filter_jit
def _energies(model, x):
    return jax.vmap(model.hamiltonian)(x)

"""A two-link arm (double pendulum) with joint friction: torques at both joints, or one (acrobot, pendubot).

State x = (q1, q2, p1, p2): q1 the shoulder angle from the downward vertical, q2 the elbow angle
relative to the first link, p = M(q) dq/dt. H = p^T M(q)^-1 p / 2 + V(q) with

    M(q) = [[a + 2 b cos q2, c + b cos q2], [c + b cos q2, c]],
    a = I1 + I2 + m1 lc1^2 + m2 (l1^2 + lc2^2),  b = m2 l1 lc2,  c = I2 + m2 lc2^2,
    V(q) = (m1 lc1 + m2 l1) g (1 - cos q1) + m2 lc2 g (1 - cos(q1 + q2)),

(I1, I2 the links' inertias about their centres of mass, lc1, lc2 the distances of those from
the joints), canonical J, and R on the momenta: each joint's friction torque
b_i v_i + mu_i v_i / sqrt(v_i^2 + delta^2) (viscous and smooth Coulomb), so
R = diag(0, 0, b_1 + mu_1 / sqrt(v_1^2 + delta^2), b_2 + mu_2 / sqrt(v_2^2 + delta^2)),
v = M(q)^-1 p. Inputs: a torque on each actuated joint's momentum.
"""

from __future__ import annotations

from typing import ClassVar

import jax.numpy as jnp
import numpy as np

from .part import AbstractPart, Parameter

_PARAMETERS = (
    Parameter("m1", 1.0, ">0", "mass of link 1"),
    Parameter("m2", 1.0, ">0", "mass of link 2"),
    Parameter("l1", 1.0, ">0", "length of link 1 (shoulder to elbow)"),
    Parameter("lc1", 0.5, ">=0", "shoulder to link 1's centre of mass"),
    Parameter("lc2", 0.5, ">=0", "elbow to link 2's centre of mass"),
    Parameter("I1", 1.0 / 12, ">=0", "inertia of link 1 about its centre of mass"),
    Parameter("I2", 1.0 / 12, ">=0", "inertia of link 2 about its centre of mass"),
    Parameter("g", 9.81, ">=0", "gravitational acceleration"),
    Parameter("b1", 0.1, ">=0", "viscous friction of joint 1"),
    Parameter("b2", 0.1, ">=0", "viscous friction of joint 2"),
    Parameter("mu1", 0.0, ">=0", "Coulomb friction torque of joint 1"),
    Parameter("mu2", 0.0, ">=0", "Coulomb friction torque of joint 2"),
    Parameter("delta", 0.05, ">0", "velocity over which the Coulomb torque turns smoothly"),
)
_VELOCITIES = {2: ("v1", "(M(q)^-1 p)_1"), 3: ("v2", "(M(q)^-1 p)_2")}
_J = ((0.0, 0.0, 1.0, 0.0), (0.0, 0.0, 0.0, 1.0), (-1.0, 0.0, 0.0, 0.0), (0.0, -1.0, 0.0, 0.0))


class AbstractTwoLink(AbstractPart):
    """The two-link arm's physics; the kinds below differ only in which joints are driven."""

    m1: float
    m2: float
    l1: float
    lc1: float
    lc2: float
    I1: float
    I2: float
    g: float
    b1: float
    b2: float
    mu1: float
    mu2: float
    delta: float

    parameters: ClassVar[tuple[Parameter, ...]] = _PARAMETERS
    coordinates: ClassVar[tuple[str, ...]] = ("q1", "q2", "p1", "p2")
    velocity_coordinates: ClassVar[dict[int, tuple[str, str]]] = _VELOCITIES
    interconnection: ClassVar[tuple[tuple[float, ...], ...]] = _J
    dissipative: ClassVar[tuple[int, ...]] = (2, 3)
    separable: ClassVar[bool] = False
    angles: ClassVar[tuple[int, ...]] = (0, 1)

    def inertia_constants(self) -> tuple[float, float, float]:
        """(a, b, c) of M(q) = [[a + 2 b cos q2, c + b cos q2], [c + b cos q2, c]]."""
        a = self.I1 + self.I2 + self.m1 * self.lc1**2 + self.m2 * (self.l1**2 + self.lc2**2)
        return a, self.m2 * self.l1 * self.lc2, self.I2 + self.m2 * self.lc2**2

    def mass_matrix(self, q):
        """M(q) [2, 2] at the angles q [2] (or [..., 2, 2] at q [..., 2], in NumPy or JAX alike)."""
        a, b, c = self.inertia_constants()
        xp = jnp if not isinstance(q, np.ndarray) else np
        cos2 = xp.cos(q[..., 1])
        row1 = xp.stack([a + 2 * b * cos2, c + b * cos2], axis=-1)
        row2 = xp.stack([c + b * cos2, c + 0 * cos2], axis=-1)
        return xp.stack([row1, row2], axis=-2)

    def potential(self, q):
        return (self.m1 * self.lc1 + self.m2 * self.l1) * self.g * (1 - jnp.cos(q[0])) + self.m2 * self.lc2 * self.g * (
            1 - jnp.cos(q[0] + q[1])
        )

    def _velocity(self, x):
        return jnp.linalg.solve(self.mass_matrix(x[:2]), x[2:])

    def hamiltonian(self, x):
        return 0.5 * jnp.dot(x[2:], self._velocity(x)) + self.potential(x[:2])

    def dissipation(self, x):
        v = self._velocity(x)
        b = jnp.asarray([self.b1, self.b2], x.dtype)
        mu = jnp.asarray([self.mu1, self.mu2], x.dtype)
        r = b + mu / jnp.sqrt(v**2 + jnp.asarray(self.delta, x.dtype) ** 2)
        return jnp.zeros((4, 4), x.dtype).at[2, 2].set(r[0]).at[3, 3].set(r[1])

    def to_velocities(self, states: np.ndarray) -> np.ndarray:
        out = np.array(states, dtype=np.float64, copy=True)
        out[..., 2:] = np.linalg.solve(self.mass_matrix(out[..., :2]), out[..., 2:, None])[..., 0]
        return out

    def training_form(self, *, velocities: bool = False) -> dict:
        """With momenta, the general form; with measured velocities (``simulate --velocities``), a
        configuration-dependent mass and the known input map: a torque on each driven joint, and
        R's Coulomb term where a joint has Coulomb friction (``mu1`` or ``mu2`` > 0)."""
        form = {**super().training_form(), "dissipation_diagonal": True}
        if not velocities:
            return form
        del form["input_on"], form["hamiltonian"]  # a full mass sets both: forces on the momenta, H = v^T M v / 2 + V
        form = {**form, "velocities": True, "mass": "configuration", "input_map": ",".join(map(str, self.actuated))}
        # Joints with Coulomb friction: R's smooth Coulomb term (what the learned R alone misses).
        return {**form, "friction": "coulomb"} if self.mu1 > 0 or self.mu2 > 0 else form


class TwoLinkArm(AbstractTwoLink):
    kind: ClassVar[str] = "two-link-arm"
    inputs: ClassVar[tuple[str, ...]] = ("tau1", "tau2")
    actuated: ClassVar[tuple[int, ...]] = (2, 3)


class Acrobot(AbstractTwoLink):
    kind: ClassVar[str] = "acrobot"
    inputs: ClassVar[tuple[str, ...]] = ("tau2",)
    actuated: ClassVar[tuple[int, ...]] = (3,)


class Pendubot(AbstractTwoLink):
    kind: ClassVar[str] = "pendubot"
    inputs: ClassVar[tuple[str, ...]] = ("tau1",)
    actuated: ClassVar[tuple[int, ...]] = (2,)

"""A damped pendulum: a point mass m on a massless rod of length l.

State x = (theta, p) with p = m l^2 dtheta/dt, H = p^2 / (2 m l^2) + m g l (1 - cos theta),
J = [[0, 1], [-1, 0]], R = diag(0, b) (a damping torque b dtheta/dt), one input: a torque.
"""

from __future__ import annotations

from typing import ClassVar

import jax.numpy as jnp

from .part import AbstractPart, Parameter, square


class Pendulum(AbstractPart):
    m: float
    l: float  # noqa: E741 - the rod length, as the kind's spec names it
    g: float
    b: float

    kind: ClassVar[str] = "pendulum"
    parameters: ClassVar[tuple[Parameter, ...]] = (
        Parameter("m", 1.0, ">0", "mass"),
        Parameter("l", 1.0, ">0", "rod length"),
        Parameter("g", 9.81, ">0", "gravitational acceleration"),
        Parameter("b", 0.0, ">=0", "damping: R = diag(0, b)"),
    )
    coordinates: ClassVar[tuple[str, ...]] = ("theta", "p")
    velocity_coordinates: ClassVar[dict[int, tuple[str, str]]] = {1: ("omega", "p / (m l^2)")}
    inputs: ClassVar[tuple[str, ...]] = ("torque",)
    actuated: ClassVar[tuple[int, ...]] = (1,)
    interconnection: ClassVar[tuple[tuple[float, ...], ...]] = ((0.0, 1.0), (-1.0, 0.0))
    dissipative: ClassVar[tuple[int, ...]] = (1,)
    angles: ClassVar[tuple[int, ...]] = (0,)  # theta: it may swing over the top

    def masses(self) -> dict[int, float]:
        return {1: self.m * square(self.l)}

    def hamiltonian(self, x):
        theta, p = x[0], x[1]
        return p**2 / (2 * self.m * square(self.l)) + self.m * self.g * self.l * (1 - jnp.cos(theta))

    def dissipation(self, x):
        return jnp.diag(jnp.asarray([0.0, self.b], x.dtype))

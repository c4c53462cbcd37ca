"""A Duffing oscillator: a mass on a hardening (a > 0) spring with linear damping.

State x = (dq, p), H = p^2 / 2m + k dq^2 / 2 + a dq^4 / 4, J = [[0, 1], [-1, 0]],
R = diag(0, b), one input: a force on the mass.
"""

from __future__ import annotations

from typing import ClassVar

import jax.numpy as jnp

from .part import AbstractPart, Parameter


class Duffing(AbstractPart):
    m: float
    k: float
    a: float
    b: float

    kind: ClassVar[str] = "duffing"
    parameters: ClassVar[tuple[Parameter, ...]] = (
        Parameter("m", 1.0, ">0", "mass"),
        Parameter("k", 1.0, ">0", "linear spring constant"),
        Parameter("a", 1.0, ">=0", "cubic spring constant (force a dq^3)"),
        Parameter("b", 0.0, ">=0", "linear damping coefficient"),
    )
    coordinates: ClassVar[tuple[str, ...]] = ("dq", "p")
    velocity_coordinates: ClassVar[dict[int, tuple[str, str]]] = {1: ("v", "p / m")}
    inputs: ClassVar[tuple[str, ...]] = ("force",)
    actuated: ClassVar[tuple[int, ...]] = (1,)
    interconnection: ClassVar[tuple[tuple[float, ...], ...]] = ((0.0, 1.0), (-1.0, 0.0))
    dissipative: ClassVar[tuple[int, ...]] = (1,)

    def masses(self) -> dict[int, float]:
        return {1: self.m}

    def hamiltonian(self, x):
        dq, p = x[0], x[1]
        return p**2 / (2 * self.m) + self.k * dq**2 / 2 + self.a * dq**4 / 4

    def dissipation(self, x):
        return jnp.diag(jnp.asarray([0.0, self.b], x.dtype))

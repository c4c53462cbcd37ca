"""A series RLC loop.

State x = (q, phi): the capacitor's charge and the inductor's flux linkage, H = q^2 / 2C +
phi^2 / 2L, J = [[0, 1], [-1, 0]], R = diag(0, R) (the resistor, on the current phi / L),
one input: a voltage in series. So dq/dt = phi / L and dphi/dt = -q / C - R phi / L + V.
"""

from __future__ import annotations

from typing import ClassVar

import jax.numpy as jnp

from .part import AbstractPart, Parameter


class RLC(AbstractPart):
    L: float
    C: float
    R: float

    kind: ClassVar[str] = "rlc"
    parameters: ClassVar[tuple[Parameter, ...]] = (
        Parameter("L", 1.0, ">0", "inductance"),
        Parameter("C", 1.0, ">0", "capacitance"),
        Parameter("R", 0.0, ">=0", "resistance"),
    )
    coordinates: ClassVar[tuple[str, ...]] = ("q", "phi")
    velocity_coordinates: ClassVar[dict[int, tuple[str, str]]] = {1: ("i", "phi / L")}
    inputs: ClassVar[tuple[str, ...]] = ("voltage",)
    actuated: ClassVar[tuple[int, ...]] = (1,)
    interconnection: ClassVar[tuple[tuple[float, ...], ...]] = ((0.0, 1.0), (-1.0, 0.0))
    dissipative: ClassVar[tuple[int, ...]] = (1,)

    def masses(self) -> dict[int, float]:
        return {1: self.L}

    def hamiltonian(self, x):
        q, phi = x[0], x[1]
        return q**2 / (2 * self.C) + phi**2 / (2 * self.L)

    def dissipation(self, x):
        return jnp.diag(jnp.asarray([0.0, self.R], x.dtype))

"""A permanent-magnet DC motor: an electrical and a rotational port joined by a gyrator.

State x = (phi, p): the armature's flux linkage L i and the rotor's angular momentum J w,
H = phi^2 / 2L + p^2 / 2J, J_struct = [[0, -K], [K, 0]] (the motor constant K couples
current and torque), R = diag(R, b) (armature resistance, bearing friction), one input:
the armature voltage. So dphi/dt = -R i - K w + V and dp/dt = K i - b w.
"""

from __future__ import annotations

from typing import ClassVar

import jax.numpy as jnp
import numpy as np

from .part import AbstractPart, Parameter


class DCMotor(AbstractPart):
    L: float
    R: float
    K: float
    J: float
    b: float

    kind: ClassVar[str] = "dc-motor"
    parameters: ClassVar[tuple[Parameter, ...]] = (
        Parameter("L", 0.5, ">0", "armature inductance"),
        Parameter("R", 1.0, ">0", "armature resistance"),
        Parameter("K", 0.8, ">0", "motor constant (torque per ampere, volt per rad/s)"),
        Parameter("J", 0.1, ">0", "rotor inertia"),
        Parameter("b", 0.05, ">=0", "bearing friction"),
    )
    coordinates: ClassVar[tuple[str, ...]] = ("phi", "p")
    inputs: ClassVar[tuple[str, ...]] = ("voltage",)
    actuated: ClassVar[tuple[int, ...]] = (0,)
    interconnection: ClassVar[tuple[tuple[float, ...], ...]] = ((0.0, -1.0), (1.0, 0.0))  # times K
    dissipative: ClassVar[tuple[int, ...]] = (0, 1)

    def structure_matrix(self) -> np.ndarray:
        return self.K * np.asarray(self.interconnection, dtype=np.float64)

    def hamiltonian(self, x):
        phi, p = x[0], x[1]
        return phi**2 / (2 * self.L) + p**2 / (2 * self.J)

    def dissipation(self, x):
        return jnp.diag(jnp.asarray([self.R, self.b], x.dtype))

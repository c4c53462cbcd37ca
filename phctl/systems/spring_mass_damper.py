"""The spring-mass-damper of the paper (section 3.1, appendix B).

State x = (dq, p): spring elongation and momentum of the mass. Damping force
b qdot^3, so R = diag(0, b p^2 / m^2). One input: a force on the mass.
"""

from __future__ import annotations

from typing import ClassVar

import jax.numpy as jnp

from ..errors import InvalidInputError
from .base import AbstractPortHamiltonian


class SpringMassDamper(AbstractPortHamiltonian):
    mass: float
    stiffness: float
    damping: float

    kind: ClassVar[str] = "spring-mass-damper"
    # Parameter names on the command line, with defaults, and the constraint each obeys.
    parameters: ClassVar[dict[str, float]] = {"m": 1.0, "k": 1.0, "b": 0.0}

    @classmethod
    def from_params(cls, params: dict[str, float]) -> SpringMassDamper:
        p = {**cls.parameters, **params}
        if not p["m"] > 0:
            raise InvalidInputError(f"spring-mass-damper needs m > 0, got m={p['m']:g}")
        if not p["k"] > 0:
            raise InvalidInputError(f"spring-mass-damper needs k > 0, got k={p['k']:g}")
        if not p["b"] >= 0:
            raise InvalidInputError(f"spring-mass-damper needs b >= 0, got b={p['b']:g}")
        return cls(mass=float(p["m"]), stiffness=float(p["k"]), damping=float(p["b"]))

    @property
    def state_dim(self) -> int:
        return 2

    @property
    def control_dim(self) -> int:
        return 1

    def describe(self) -> dict:
        return {"kind": self.kind, "params": {"m": self.mass, "k": self.stiffness, "b": self.damping}}

    def hamiltonian(self, x):
        dq, p = x[0], x[1]
        return p**2 / (2 * self.mass) + self.stiffness * dq**2 / 2

    def structure(self, x):
        return jnp.array([[0.0, 1.0], [-1.0, 0.0]], dtype=x.dtype)

    def dissipation(self, x):
        p = x[1]
        zero = jnp.zeros((), x.dtype)
        r = self.damping * p**2 / self.mass**2
        return jnp.stack([jnp.stack([zero, zero]), jnp.stack([zero, r])])

    def input_matrix(self, x):
        return jnp.array([[0.0], [1.0]], dtype=x.dtype)

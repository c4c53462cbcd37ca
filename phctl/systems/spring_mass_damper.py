"""The spring-mass-damper of the paper (section 3.1, appendix B), with a cubic or linear damper.

State x = (dq, p): spring elongation and momentum of the mass, H = p^2 / 2m + k dq^2 / 2,
J = [[0, 1], [-1, 0]]. The damping force is b qdot^3 (``law=cubic``, the paper's, so
R = diag(0, b p^2 / m^2)) or b qdot (``law=linear``, R = diag(0, b)). One input: a force
on the mass.
"""

from __future__ import annotations

from typing import ClassVar

import equinox as eqx
import jax.numpy as jnp

from .part import AbstractPart, Parameter, square


class SpringMassDamper(AbstractPart):
    mass: float
    stiffness: float
    damping: float
    law: str = eqx.field(static=True, default="cubic")

    kind: ClassVar[str] = "spring-mass-damper"
    parameters: ClassVar[tuple[Parameter, ...]] = (
        Parameter("m", 1.0, ">0", "mass"),
        Parameter("k", 1.0, ">0", "spring constant"),
        Parameter("b", 0.0, ">=0", "damping coefficient"),
        Parameter("law", "cubic", ("cubic", "linear"), "damping force b qdot^3 (cubic) or b qdot (linear)"),
    )
    coordinates: ClassVar[tuple[str, ...]] = ("dq", "p")
    velocity_coordinates: ClassVar[dict[int, tuple[str, str]]] = {1: ("v", "p / m")}
    inputs: ClassVar[tuple[str, ...]] = ("force",)
    actuated: ClassVar[tuple[int, ...]] = (1,)
    interconnection: ClassVar[tuple[tuple[float, ...], ...]] = ((0.0, 1.0), (-1.0, 0.0))
    dissipative: ClassVar[tuple[int, ...]] = (1,)

    @classmethod
    def _build(cls, values: dict):
        return cls(mass=values["m"], stiffness=values["k"], damping=values["b"], law=values["law"])

    def params(self) -> dict:
        out: dict[str, float | str] = {"m": self.mass, "k": self.stiffness, "b": self.damping}
        if self.law != "cubic":  # the paper's law is written as before, so its data files keep their bytes
            out["law"] = self.law
        return out

    def masses(self) -> dict[int, float]:
        return {1: self.mass}

    def hamiltonian(self, x):
        dq, p = x[0], x[1]
        return p**2 / (2 * self.mass) + self.stiffness * dq**2 / 2

    def dissipation(self, x):
        p = x[1]
        zero = jnp.zeros((), x.dtype)
        r = self.damping * p**2 / square(self.mass) if self.law == "cubic" else jnp.asarray(self.damping, x.dtype)
        return jnp.stack([jnp.stack([zero, zero]), jnp.stack([zero, r])])

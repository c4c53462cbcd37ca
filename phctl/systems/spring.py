"""A massless spring (or torsion bar): one coordinate, no input.

State x = (dq,): its elongation (or twist), H = k dq^2 / 2, J = [[0]], R = [[0]]. On its
own it does nothing; wired between two masses, dq/dt is the difference of their velocities
and the spring's force acts on both. Two capacitors' shared charge is the same part, with
k = 1 / C.
"""

from __future__ import annotations

from typing import ClassVar

import jax.numpy as jnp

from .part import AbstractPart, Parameter


class Spring(AbstractPart):
    k: float

    kind: ClassVar[str] = "spring"
    parameters: ClassVar[tuple[Parameter, ...]] = (Parameter("k", 1.0, ">0", "spring constant"),)
    coordinates: ClassVar[tuple[str, ...]] = ("dq",)
    inputs: ClassVar[tuple[str, ...]] = ()
    actuated: ClassVar[tuple[int, ...]] = ()
    interconnection: ClassVar[tuple[tuple[float, ...], ...]] = ((0.0,),)
    dissipative: ClassVar[tuple[int, ...]] = ()

    def hamiltonian(self, x):
        return self.k * x[0] ** 2 / 2

    def dissipation(self, x):
        return jnp.zeros((1, 1), x.dtype)

"""A kind of part: a port-Hamiltonian system with named parameters, coordinates and inputs.

A kind declares its parameters (with defaults and constraints), the names of its state
coordinates and inputs, and its true H, J, R and G. ``phctl simulate`` builds parts from
specs like ``duffing:m=1,k=2,a=0.5,b=0.1``; ``phctl train --structure-of KIND`` takes the J
it declares and the R and H forms that make a learned energy of that kind identifiable
(:meth:`AbstractPart.training_form`); a system file wires parts by coordinate name.
"""

from __future__ import annotations

import dataclasses
import math
from typing import ClassVar

import jax.numpy as jnp
import numpy as np

from .._runtime.precision import beyond_range, range_text
from ..errors import InvalidInputError
from .base import AbstractPortHamiltonian


@dataclasses.dataclass(frozen=True)
class Parameter:
    """One parameter of a kind: its name, default (None: required), constraint and meaning.

    ``constraint`` is ">0", ">=0", "any" (any finite number) or a tuple of allowed words.
    """

    name: str
    default: float | str | None
    constraint: str | tuple[str, ...]
    meaning: str

    def check(self, kind: str, value, dtype=np.float64) -> float | str:
        """The value, checked: a word of the tuple, or a number that meets the constraint and stays
        finite (and > 0 where it must be) once cast to ``dtype``, the dtype it is computed in."""
        if isinstance(self.constraint, tuple):
            if value not in self.constraint:
                raise InvalidInputError(
                    f"{kind} parameter {self.name} must be one of {', '.join(self.constraint)}, got {value!r}"
                )
            return str(value)
        if isinstance(value, str):
            try:
                value = float(value)
            except ValueError:
                raise InvalidInputError(f"parameter {self.name} of {kind} must be a number, got {value!r}") from None
        try:
            value = float(value)
        except (OverflowError, TypeError, ValueError):  # an integer beyond float64, or not a number at all
            raise InvalidInputError(f"parameter {self.name} of {kind} must be a finite number") from None
        bad = not math.isfinite(value) or (
            (self.constraint == ">0" and not value > 0) or (self.constraint == ">=0" and not value >= 0)
        )
        if bad:
            need = {">0": "> 0", ">=0": ">= 0"}.get(str(self.constraint), "a finite number")
            raise InvalidInputError(f"{kind} needs {self.name} {need}, got {self.name}={value:g}")
        wide = np.dtype(dtype) == np.float64
        if beyond_range(value, wide) is not None:
            raise InvalidInputError(
                f"{kind} parameter {self.name}={value:g} is {range_text(wide)}", param=() if wide else "x64"
            )
        with np.errstate(under="ignore"):
            if self.constraint == ">0" and not np.asarray(value, dtype) > 0:
                raise InvalidInputError(
                    f"{kind} needs {self.name} > 0, got {self.name}={value:g}, which is 0 in {np.dtype(dtype).name}; "
                    "give a larger value"
                )
        return value


def square(x: float) -> float:
    """``x**2`` as Python computes it (the same bits), but inf where Python raises OverflowError:
    a parameter may be as large as float64 holds (under x64), its square not."""
    try:
        return x**2
    except OverflowError:
        return math.inf


class AbstractPart(AbstractPortHamiltonian):
    """A kind of part. Concrete kinds set the class variables and H, R, G; J is constant.

    Class variables:
        kind: the name in specs (``duffing``).
        parameters: the :class:`Parameter` s, in order.
        coordinates: the state coordinates' names (``("dq", "p")``).
        inputs: the inputs' names (``("force",)``; empty for an unforced part).
        actuated: the coordinate each input drives (G has a single 1 in each column).
        interconnection: J as nested lists, when it is the same for every parameter value
            (otherwise the kind overrides :meth:`structure_matrix`).
        dissipative: the coordinates R can be non-zero on (indices).
        diagonal_dissipation: whether R is diagonal (each coordinate's losses separate).
        separable: whether H is V(first half) + T(second half).
        angles: the coordinates that are angles (H, R and G are 2 pi-periodic in them).
        velocity_coordinates: the momenta a sensor measures as velocities, {coordinate: (the
            velocity's name, how it follows from the momentum)} (``phctl simulate --velocities``);
            :meth:`masses` gives the masses. Empty for a kind without masses (a DC motor's flux
            and momentum are not a (position, velocity) pair).
    """

    kind: ClassVar[str]
    parameters: ClassVar[tuple[Parameter, ...]]
    coordinates: ClassVar[tuple[str, ...]]
    inputs: ClassVar[tuple[str, ...]]
    actuated: ClassVar[tuple[int, ...]]
    interconnection: ClassVar[tuple[tuple[float, ...], ...]]
    dissipative: ClassVar[tuple[int, ...]]
    diagonal_dissipation: ClassVar[bool] = True
    separable: ClassVar[bool] = True
    angles: ClassVar[tuple[int, ...]] = ()
    velocity_coordinates: ClassVar[dict[int, tuple[str, str]]] = {}

    @property
    def state_dim(self) -> int:
        return len(self.coordinates)

    @property
    def control_dim(self) -> int:
        return len(self.inputs)

    @classmethod
    def from_params(cls, params: dict, *, dtype=np.float64):
        """Build from ``{name: value}``; missing parameters take their defaults.

        Every number must stay finite (and > 0 where it must be) in ``dtype``, the dtype the part
        is computed in (:meth:`Parameter.check`)."""
        known = {p.name: p for p in cls.parameters}
        unknown = [k for k in params if k not in known]
        if unknown:
            raise InvalidInputError(
                f"{cls.kind} has no parameter {unknown[0]!r}; its parameters are {', '.join(known)}"
            )
        values = {}
        for p in cls.parameters:
            if p.name not in params and p.default is None:
                raise InvalidInputError(f"{cls.kind} needs parameter {p.name} ({p.meaning})")
            values[p.name] = p.check(cls.kind, params.get(p.name, p.default), dtype)
        return cls._build(values)

    @classmethod
    def _build(cls, values: dict):
        return cls(**values)

    def params(self) -> dict:
        """The parameters' values, by name."""
        return {p.name: getattr(self, p.name) for p in self.parameters}

    def describe(self) -> dict:
        return {"kind": self.kind, "params": self.params()}

    def masses(self) -> dict[int, float]:
        """The mass m of each momentum in ``velocity_coordinates`` (p = m v)."""
        return {}

    def to_velocities(self, states: np.ndarray) -> np.ndarray:
        """``states`` [..., n] with each momentum of ``velocity_coordinates`` as its velocity
        (p / m here; a linkage's M(q)^-1 p)."""
        out = np.array(states, dtype=np.float64, copy=True)
        for i, mass in self.masses().items():
            out[..., i] = out[..., i] * (1.0 / mass)  # as simulate always scaled them: the same bits
        return out

    def structure_matrix(self) -> np.ndarray:
        """J, constant in x for every kind here."""
        return np.asarray(self.interconnection, dtype=np.float64)

    def structure(self, x):
        return jnp.asarray(self.structure_matrix(), dtype=x.dtype)

    def input_matrix(self, x):
        G = np.zeros((self.state_dim, self.control_dim))
        for j, i in enumerate(self.actuated):
            G[i, j] = 1.0
        return jnp.asarray(G, dtype=x.dtype)

    def training_form(self, *, velocities: bool = False) -> dict:
        """The PHNN options that give a learned model of this kind its J and an identifiable energy
        (``velocities``: for data in measured velocities; a kind with constant masses trains them
        as before, in the momenta's form).

        Returns ``Architecture`` fields: ``dissipation_on``, ``dissipation_diagonal``,
        ``hamiltonian``, ``input_on`` and, for a kind with angles, ``periodic``; the J to
        train with is :meth:`structure_matrix`.
        """
        n = self.state_dim
        periodic = {"periodic": ",".join(map(str, self.angles))} if self.angles else {}
        if not self.dissipative:  # a lossless kind: no R to learn
            return {
                "dissipation": "none",
                "hamiltonian": "separable" if self.separable and n % 2 == 0 else "general",
                **periodic,
            }
        return {
            "dissipation_on": ",".join(map(str, self.dissipative)),
            "dissipation_diagonal": self.diagonal_dissipation,
            "hamiltonian": "separable" if self.separable and n % 2 == 0 else "general",
            "input_on": ",".join(map(str, sorted(set(self.actuated)))) if self.inputs else "all",
            **periodic,
        }

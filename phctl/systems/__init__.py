"""Ground-truth port-Hamiltonian systems, and the registry of kinds of parts that names them.

Adding a kind of part: write one module with an :class:`AbstractPart` subclass (its
parameters, coordinates, inputs, H, J, R and G) and add it to ``KINDS`` below.
"""

from __future__ import annotations

import sys
from typing import Any

from ..errors import InvalidInputError
from .base import AbstractPortHamiltonian as AbstractPortHamiltonian
from .composite import Composite as Composite
from .composite import assemble as assemble
from .coupling_matrix import SparseCoupling as SparseCoupling
from .coupling_matrix import chain_coupling as chain_coupling
from .coupling_matrix import check_coupling as check_coupling
from .coupling_matrix import coupling_from_json as coupling_from_json
from .coupling_matrix import coupling_to_json as coupling_to_json
from .dc_motor import DCMotor as DCMotor
from .duffing import Duffing as Duffing
from .part import AbstractPart as AbstractPart
from .part import Parameter as Parameter
from .pendulum import Pendulum as Pendulum
from .rlc import RLC as RLC
from .spring import Spring as Spring
from .spring_mass_damper import SpringMassDamper as SpringMassDamper
from .two_link import AbstractTwoLink as AbstractTwoLink
from .two_link import Acrobot as Acrobot
from .two_link import Pendubot as Pendubot
from .two_link import TwoLinkArm as TwoLinkArm

KINDS: dict[str, type[AbstractPart]] = {
    cls.kind: cls for cls in (SpringMassDamper, Duffing, Pendulum, RLC, DCMotor, Spring, TwoLinkArm, Acrobot, Pendubot)
}


def parse_subsystem(spec: str, *, dtype: Any = "float64") -> AbstractPart:
    """'spring-mass-damper:m=1,k=1.2,b=1.7' -> a part (missing parameters take defaults).

    ``dtype`` is the dtype the part is computed in: every number must stay finite in it (and
    > 0 where it must be), so that a parameter written as 1e39 is refused where float32 computes it.
    """
    kind, _, rest = spec.partition(":")
    kind = kind.strip()
    if kind not in KINDS:
        known = ", ".join(sorted(KINDS))
        raise InvalidInputError(
            f"unknown subsystem kind {kind!r} in {spec!r}; known kinds: {known} (see 'phctl kinds')"
        )
    cls = KINDS[kind]
    params: dict[str, str] = {}
    for item in filter(None, (s.strip() for s in rest.split(","))):
        name, eq, value = item.partition("=")
        name = name.strip()
        if not eq or name not in {p.name for p in cls.parameters}:
            allowed = ", ".join(
                f"{p.name}=<{'|'.join(p.constraint) if isinstance(p.constraint, tuple) else 'number'}>"
                for p in cls.parameters
            )
            raise InvalidInputError(f"bad parameter {item!r} for {kind}; expected {allowed}")
        params[name] = value.strip()
    return cls.from_params(params, dtype=dtype)


def kinds_table() -> list[dict]:
    """Every kind: name, parameters (default, constraint, meaning), coordinates, inputs, summary."""
    rows = []
    for cls in KINDS.values():
        summary = (sys.modules[cls.__module__].__doc__ or "").strip().split("\n")[0]  # the kind's module docstring
        rows.append(
            {
                "kind": cls.kind,
                "parameters": [
                    {
                        "name": p.name,
                        "default": p.default,
                        "constraint": list(p.constraint) if isinstance(p.constraint, tuple) else p.constraint,
                        "meaning": p.meaning,
                    }
                    for p in cls.parameters
                ],
                "coordinates": list(cls.coordinates),
                # As simulate --velocities writes them: each momentum with a mass as its velocity.
                "velocity_coordinates": [
                    f"{cls.velocity_coordinates[i][0]} = {cls.velocity_coordinates[i][1]}"
                    if i in cls.velocity_coordinates
                    else c
                    for i, c in enumerate(cls.coordinates)
                ]
                if cls.velocity_coordinates
                else None,
                "inputs": list(cls.inputs),
                "summary": summary,
            }
        )
    return rows


def system_from_description(desc: dict[str, Any]):
    """Inverse of ``describe()``: rebuild a true system recorded in a data file."""
    if desc.get("kind") == "composite":
        import numpy as np

        if "models" in desc:  # distinct models and which each subsystem is
            models = [system_from_description(d) for d in desc["models"]]
            subs = [models[a] for a in desc["assignment"]]
        else:
            subs = [system_from_description(d) for d in desc["subsystems"]]
        C = desc["coupling"]
        if isinstance(C, dict):
            return Composite(subs, coupling_from_json(C))
        return Composite(subs, np.asarray(C, dtype=float))
    kind: Any = desc.get("kind")  # any JSON value; dict.get gives None for a missing or unknown one
    cls = KINDS.get(kind)
    if cls is None:
        raise InvalidInputError(f"unknown subsystem kind {desc.get('kind')!r} in system description")
    return cls.from_params(desc.get("params", {}))


def describe_system(system) -> dict:
    """JSON of a true system; a composite lists its distinct models once and C sparsely."""
    if isinstance(system, Composite):
        return {
            "kind": "composite",
            "models": [describe_system(m) for m in system.models],
            "assignment": list(system.assignment),
            "coupling": coupling_to_json(system),
        }
    return system.describe()

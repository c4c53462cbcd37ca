"""Ground-truth port-Hamiltonian systems, and the registry that names them.

Adding a kind of subsystem: write one module with an ``AbstractPortHamiltonian``
subclass that has ``kind``, ``parameters``, ``from_params`` and ``describe``, and
add it to ``KINDS`` below.
"""

from __future__ import annotations

from ..errors import InvalidInputError
from .base import AbstractPortHamiltonian as AbstractPortHamiltonian
from .composite import Composite as Composite
from .composite import chain_coupling as chain_coupling
from .composite import check_coupling as check_coupling
from .composite import compose as compose
from .spring_mass_damper import SpringMassDamper as SpringMassDamper

KINDS = {SpringMassDamper.kind: SpringMassDamper}


def parse_subsystem(spec: str):
    """'spring-mass-damper:m=1,k=1.2,b=1.7' -> a system (missing parameters take defaults)."""
    kind, _, rest = spec.partition(":")
    kind = kind.strip()
    if kind not in KINDS:
        known = ", ".join(sorted(KINDS))
        raise InvalidInputError(f"unknown subsystem kind {kind!r} in {spec!r}; known kinds: {known}")
    cls = KINDS[kind]
    params: dict[str, float] = {}
    for item in filter(None, (s.strip() for s in rest.split(","))):
        name, eq, value = item.partition("=")
        name = name.strip()
        if not eq or name not in cls.parameters:
            allowed = ", ".join(f"{k}=<number>" for k in cls.parameters)
            raise InvalidInputError(f"bad parameter {item!r} for {kind}; expected {allowed}")
        try:
            params[name] = float(value)
        except ValueError:
            raise InvalidInputError(f"parameter {name} of {kind} must be a number, got {value!r}") from None
    return cls.from_params(params)


def system_from_description(desc: dict):
    """Inverse of ``describe()``: rebuild a true system recorded in a data file."""
    if desc.get("kind") == "composite":
        subs = [system_from_description(d) for d in desc["subsystems"]]
        import numpy as np

        return Composite(subs, np.asarray(desc["coupling"], dtype=float))
    cls = KINDS.get(desc.get("kind"))
    if cls is None:
        raise InvalidInputError(f"unknown subsystem kind {desc.get('kind')!r} in system description")
    return cls.from_params(desc.get("params", {}))


def describe_system(system) -> dict:
    if isinstance(system, Composite):
        import numpy as np

        return {
            "kind": "composite",
            "subsystems": [describe_system(s) for s in system.subsystems],
            "coupling": np.asarray(system.coupling).tolist(),
        }
    return system.describe()

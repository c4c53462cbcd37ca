"""Ground-truth port-Hamiltonian systems, and the registry that names them.

Adding a kind of subsystem: write one module with an ``AbstractPortHamiltonian``
subclass that has ``kind``, ``parameters``, ``from_params`` and ``describe``, and
add it to ``KINDS`` below.
"""

from __future__ import annotations

from typing import Any

from ..errors import InvalidInputError
from .base import AbstractPortHamiltonian as AbstractPortHamiltonian
from .composite import Composite as Composite
from .composite import SparseCoupling as SparseCoupling
from .composite import StateCoupling as StateCoupling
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


def coupling_to_json(C) -> dict:
    """{"shape": [n, n], "upper": [[i, j, C_ij], ...]}: the non-zero entries above the diagonal."""
    import numpy as np

    if isinstance(C, Composite):
        rows, cols, vals, n = (
            np.asarray(C.coupling_rows),
            np.asarray(C.coupling_cols),
            np.asarray(C.coupling_vals, np.float64),
            C.state_dim,
        )
        shape = (n, n)
    elif isinstance(C, SparseCoupling):
        rows, cols, vals, shape = np.asarray(C.rows), np.asarray(C.cols), np.asarray(C.vals, np.float64), C.shape
    else:
        C = np.asarray(C, np.float64)
        rows, cols = np.nonzero(C)
        vals, shape = C[rows, cols], C.shape
    keep = (rows < cols) & (vals != 0)
    order = np.lexsort((cols[keep], rows[keep]))
    r, c, v = rows[keep][order], cols[keep][order], vals[keep][order]
    return {"shape": [int(shape[0]), int(shape[1])], "upper": [[int(a), int(b), float(x)] for a, b, x in zip(r, c, v)]}


def coupling_from_json(obj: dict) -> SparseCoupling:
    import numpy as np

    upper = np.asarray(obj["upper"], dtype=np.float64).reshape(-1, 3)
    sc = SparseCoupling.from_upper(tuple(obj["shape"]), upper[:, 0].astype(int), upper[:, 1].astype(int), upper[:, 2])
    return SparseCoupling(sc.shape, sc.rows, sc.cols, np.asarray(sc.vals))

"""System description files (TOML) and the ``N*SPEC`` shorthand for repeated subsystems.

A system file either lists subsystems with counts, and the coupling::

    coupling = "chain"            # the paper's chain, or a .npy / .npz path (relative to the file)
    [[subsystem]]
    spec = "spring-mass-damper:m=1,k=1.2,b=1.7"   # what simulate builds
    model = "sub1"                                 # what compose uses
    count = 999
    [[subsystem]]
    spec = "spring-mass-damper:m=1,k=1.5,b=1.7"
    model = "sub2"

or names parts and wires their coordinates (C[a, b] = gain, C[b, a] = -gain)::

    [[part]]
    name = "motor"                                # [a-z][a-z0-9_]*, unique
    spec = "dc-motor:L=0.5,R=1,K=0.8,J=0.1,b=0.05"
    model = "motor1"                              # a learned submodel (compose, fit-coupling)
    [[part]]
    name = "shaft"
    spec = "spring:k=2"
    known = true                                  # the kind's own equations, not a model
    [[connect]]
    a = "shaft.dq"
    b = "motor.p"
    gain = 1.0                                    # or "fit": fit-coupling estimates it
"""

from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path
from typing import Literal

from ..errors import InvalidInputError
from ..systems import SparseCoupling, chain_coupling, parse_subsystem
from ..systems.wiring import Connection, Wiring


@dataclasses.dataclass(frozen=True)
class SystemDescription:
    """What a system file says: one entry per subsystem (counts expanded) and the coupling.

    ``coupling`` is None (one subsystem), a sparse chain C, or the path of a coupling file.
    """

    items: list[str]
    coupling: SparseCoupling | Path | None


@dataclasses.dataclass(frozen=True)
class PartEntry:
    """One [[part]] table: what ``compose`` uses for it (a model, or the kind itself if known)."""

    name: str
    spec: str
    model: str | None
    known: bool


@dataclasses.dataclass(frozen=True)
class PartsDescription:
    """A system file of named parts: the entries, and the parts (built from their specs) wired."""

    entries: list[PartEntry]
    wiring: Wiring


def _load(path: Path) -> dict:
    if not path.is_file():
        raise InvalidInputError(f"{path}: no such file (the system description)")
    try:
        return tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise InvalidInputError(f"{path}: not valid TOML ({e})") from None


def is_parts_file(path: Path) -> bool:
    """Whether a system file names parts ([[part]]) rather than listing subsystems."""
    return "part" in _load(path)


def read_parts_file(path: Path) -> PartsDescription:  # noqa: C901 - a validator: one check, and one message, per way a system file can be wrong
    """The [[part]] and [[connect]] tables of a system file; every problem is one InvalidInputError."""
    doc = _load(path)
    if "subsystem" in doc or "coupling" in doc:
        raise InvalidInputError(
            f"{path}: give [[part]] and [[connect]] tables, or [[subsystem]] and coupling, not both"
        )
    tables = doc.get("part")
    if not isinstance(tables, list) or not tables:
        raise InvalidInputError(f"{path}: needs at least one [[part]] table")
    entries = []
    for n, t in enumerate(tables, start=1):
        where = f"{path}: [[part]] number {n}"
        if not isinstance(t, dict) or not isinstance(t.get("name"), str):
            raise InvalidInputError(f'{where} needs name = "..."')
        where = f"{path}: part {t['name']!r}"
        known = t.get("known", False)
        if not isinstance(known, bool):
            raise InvalidInputError(f"{where}: known must be true or false")
        if not isinstance(t.get("spec"), str):
            what = "known = true needs" if known else "needs"
            raise InvalidInputError(f"{where} {what} spec = \"KIND:p=v,...\" (see 'phctl kinds')")
        model = t.get("model")
        if model is not None and not isinstance(model, str):
            raise InvalidInputError(f'{where}: model must be a name or hash, model = "..."')
        if known and model is not None:
            raise InvalidInputError(f"{where}: give model or known = true, not both")
        unknown = sorted(set(t) - {"name", "spec", "model", "known"})
        if unknown:
            raise InvalidInputError(f"{where}: unknown key {unknown[0]!r} (a part has name, spec, model, known)")
        entries.append(PartEntry(t["name"], t["spec"], model, known))
    connections = []
    for n, t in enumerate(doc.get("connect", []), start=1):
        where = f"{path}: [[connect]] number {n}"
        if not isinstance(t, dict) or not isinstance(t.get("a"), str) or not isinstance(t.get("b"), str):
            raise InvalidInputError(f'{where} needs a = "PART.COORDINATE" and b = "PART.COORDINATE"')
        gain = t.get("gain", 1.0)
        if gain == "fit":
            gain = None
        elif isinstance(gain, bool) or not isinstance(gain, (int, float)):
            raise InvalidInputError(f'{where}: gain must be a number or "fit", got {gain!r}')
        else:
            gain = float(gain)
        connections.append(Connection(t["a"], t["b"], gain))
    try:
        parts = tuple(parse_subsystem(e.spec) for e in entries)
        wiring = Wiring(tuple(e.name for e in entries), parts, tuple(connections))
    except InvalidInputError as e:
        raise InvalidInputError(f"{path}: {e}") from None
    return PartsDescription(entries, wiring)


def read_system_file(path: Path, key: Literal["spec", "model"]) -> SystemDescription:
    """The subsystems' ``key`` entries ("spec" for simulate, "model" for compose) and C."""
    doc = _load(path)
    entries = doc.get("subsystem")
    if not isinstance(entries, list) or not entries:
        raise InvalidInputError(f"{path}: needs at least one [[subsystem]] table")
    items = []
    for n, entry in enumerate(entries, start=1):
        if not isinstance(entry, dict) or not isinstance(entry.get(key), str):
            raise InvalidInputError(f'{path}: [[subsystem]] number {n} needs {key} = "..."')
        count = entry.get("count", 1)
        if not isinstance(count, int) or count < 1:
            raise InvalidInputError(f"{path}: [[subsystem]] number {n} has count {count!r}; need an integer >= 1")
        items.extend([entry[key]] * count)
    C = doc.get("coupling")
    if len(items) == 1 and C is None:
        return SystemDescription(items, None)
    if C == "chain":
        return SystemDescription(items, chain_coupling(len(items), sparse=True))
    if not isinstance(C, str):
        raise InvalidInputError(f'{path}: coupling must be "chain" or the path of a .npy / .npz file')
    return SystemDescription(items, path.parent / C)


def expand_repeats(specs: list[str]) -> list[str]:
    """'9*spring-mass-damper:...' stands for nine copies."""
    out = []
    for spec in specs:
        count, star, rest = spec.partition("*")
        if star and count.strip().isdigit():
            if int(count) < 1:
                raise InvalidInputError(f"repeat count in {spec!r} must be >= 1")
            out.extend([rest] * int(count))
        else:
            out.append(spec)
    return out

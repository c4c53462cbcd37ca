"""System description files (TOML) and the ``N*SPEC`` shorthand for repeated subsystems.

A system file lists subsystems with counts, and the coupling::

    coupling = "chain"            # the paper's chain, or a .npy / .npz path (relative to the file)
    [[subsystem]]
    spec = "spring-mass-damper:m=1,k=1.2,b=1.7"   # what simulate builds
    model = "sub1"                                 # what compose uses
    count = 999
    [[subsystem]]
    spec = "spring-mass-damper:m=1,k=1.5,b=1.7"
    model = "sub2"
"""

from __future__ import annotations

import dataclasses
import tomllib
from pathlib import Path
from typing import Literal

from ..errors import InvalidInputError
from ..systems import SparseCoupling, chain_coupling


@dataclasses.dataclass(frozen=True)
class SystemDescription:
    """What a system file says: one entry per subsystem (counts expanded) and the coupling.

    ``coupling`` is None (one subsystem), a sparse chain C, or the path of a coupling file.
    """

    items: list[str]
    coupling: SparseCoupling | Path | None


def read_system_file(path: Path, key: Literal["spec", "model"]) -> SystemDescription:
    """The subsystems' ``key`` entries ("spec" for simulate, "model" for compose) and C."""
    if not path.is_file():
        raise InvalidInputError(f"{path}: no such file (the system description)")
    try:
        doc = tomllib.loads(path.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise InvalidInputError(f"{path}: not valid TOML ({e})") from None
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

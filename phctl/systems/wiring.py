"""Wiring parts by name: named parts, connections between their coordinates, and the C they make.

A connection joins coordinate ``a`` of one part to coordinate ``b`` of another with a gain:
C[a, b] = gain and C[b, a] = -gain, so C stays skew-symmetric with zero diagonal blocks
whatever the gains are. A gain may be unknown (None), for ``fit-coupling`` to estimate.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import re

import numpy as np

from ..errors import InvalidInputError
from .coupling_matrix import SparseCoupling
from .part import AbstractPart

NAME = re.compile(r"[a-z][a-z0-9_]*")


@dataclasses.dataclass(frozen=True)
class Connection:
    """C[a, b] = gain, C[b, a] = -gain between coordinates named ``part.coordinate``; gain None: unknown."""

    a: str
    b: str
    gain: float | None

    @property
    def label(self) -> str:
        return f"{self.a} ~ {self.b}"


@dataclasses.dataclass(frozen=True)
class Wiring:
    """Named parts in the order of the composite state, and the connections between them."""

    names: tuple[str, ...]
    parts: tuple[AbstractPart, ...]
    connections: tuple[Connection, ...]

    def __post_init__(self):
        if len(self.names) != len(self.parts):
            raise InvalidInputError("a wiring needs one name per part")
        seen = set()
        for n in self.names:
            if not NAME.fullmatch(n):
                raise InvalidInputError(f"part name {n!r} must match [a-z][a-z0-9_]*")
            if n in seen:
                raise InvalidInputError(f"part name {n!r} is used twice")
            seen.add(n)
        for c in self.connections:
            ia, ib = self.index(c.a), self.index(c.b)
            if ia == ib:
                raise InvalidInputError(f"connection {c.label} joins a coordinate to itself")
            if self.part_of(ia) == self.part_of(ib):
                raise InvalidInputError(
                    f"connection {c.label} is inside part {self.names[self.part_of(ia)]}; "
                    "connections join different parts (a part's own J is its kind's)"
                )
            if c.gain is not None and not math.isfinite(c.gain):
                raise InvalidInputError(f'connection {c.label} has a gain of {c.gain}; give a finite number or "fit"')
        pairs = [frozenset((self.index(c.a), self.index(c.b))) for c in self.connections]
        if len(set(pairs)) != len(pairs):
            raise InvalidInputError("two connections join the same pair of coordinates")

    @functools.cached_property
    def offsets(self) -> list[int]:
        return [int(v) for v in np.concatenate([[0], np.cumsum([p.state_dim for p in self.parts])])]

    @functools.cached_property
    def _position(self) -> dict[str, int]:  # part name -> its place (computed once: wiring 1,000 parts stays linear)
        return {n: i for i, n in enumerate(self.names)}

    @property
    def state_dim(self) -> int:
        return self.offsets[-1]

    @property
    def coordinates(self) -> list[str]:
        """Every coordinate's name, ``part.coordinate``, in the order of the composite state."""
        return [f"{n}.{c}" for n, p in zip(self.names, self.parts) for c in p.coordinates]

    @property
    def inputs(self) -> list[str]:
        return [f"{n}.{i}" for n, p in zip(self.names, self.parts) for i in p.inputs]

    def index(self, coordinate: str) -> int:
        """The state index of ``part.coordinate``."""
        name, dot, coord = coordinate.partition(".")
        if not dot or name not in self._position:
            raise InvalidInputError(
                f"unknown coordinate {coordinate!r}: write PART.COORDINATE with a part among {', '.join(self.names)}"
            )
        i = self._position[name]
        part = self.parts[i]
        if coord not in part.coordinates:
            raise InvalidInputError(
                f"unknown coordinate {coordinate!r}: a {part.kind} has {', '.join(part.coordinates)}"
            )
        return self.offsets[i] + part.coordinates.index(coord)

    def part_of(self, index: int) -> int:
        return int(np.searchsorted(self.offsets, index, side="right") - 1)

    @property
    def unknown(self) -> list[Connection]:
        return [c for c in self.connections if c.gain is None]

    def coupling(self, gains: dict[str, float] | None = None) -> SparseCoupling:
        """C with the known gains, and the unknown ones from ``gains`` (by label; missing: 0)."""
        gains = gains or {}
        a = [self.index(c.a) for c in self.connections]
        b = [self.index(c.b) for c in self.connections]
        v = [c.gain if c.gain is not None else gains.get(c.label, 0.0) for c in self.connections]
        n = self.state_dim
        sc = SparseCoupling.from_upper((n, n), np.array(a, int), np.array(b, int), np.array(v, np.float64))
        return SparseCoupling(sc.shape, sc.rows, sc.cols, np.asarray(sc.vals))

    def describe(self) -> list[dict]:
        """The parts by name, kind and coordinates (what a composite records)."""
        return [
            {"name": n, "kind": p.kind, "coordinates": list(p.coordinates), "inputs": list(p.inputs)}
            for n, p in zip(self.names, self.parts)
        ]

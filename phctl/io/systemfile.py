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

Every file is checked against the limits below before anything is built from it (its size and
nesting before it is parsed); each is one InvalidInputError naming the limit.
"""

from __future__ import annotations

import dataclasses
import math
import re
import tomllib
from pathlib import Path
from typing import Literal

from .._runtime.precision import beyond_range, compute_dtype, range_text
from ..errors import InvalidInputError, UsageError
from ..systems import SparseCoupling, chain_coupling, parse_subsystem
from ..systems.wiring import Connection, Wiring

# The limits of a system file (docs/cli.md, "System files of named parts"). A valid file needs
# two levels of nesting and lines of tens of characters; the bounds leave room for any real
# system and refuse, before any allocation, a file that would take minutes or gigabytes.
MAX_FILE_BYTES = 4 * 2**20  # 4 MiB: 10,000 parts with 20,000 connections take about 2 MiB
MAX_NESTING = 16  # arrays, tables and dotted keys within one another ([[part]] is 2)
MAX_SUBSYSTEMS = 10_000  # parts or subsystems of one system, counts and N*SPEC repeats expanded
MAX_CONNECTIONS = 100_000  # [[connect]] tables
MAX_NAME = 64  # characters of a part's name
MAX_TEXT = 1_000  # characters of any other string: spec, model, coordinate, coupling path

_PART_KEYS = ("name", "spec", "model", "known")
_CONNECT_KEYS = ("a", "b", "gain")
_SUBSYSTEM_KEYS = ("spec", "model", "count")

# What the nesting scan reads: strings and comments (whose brackets and dots do not count, as
# in TOML), brackets, the separators that say whether a key or a value comes next, and runs of
# anything else; a quote that starts no string is read as a character of its own.
_TOKEN = re.compile(
    r'"""(?:[^"\\]|\\[\s\S]|"(?!""))*"{3,5}'
    r"|'''(?:[^']|'(?!''))*'{3,5}"
    r'|"(?:[^"\\\n]|\\.)*"'
    r"|'[^'\n]*'"
    r"|#[^\n]*"
    r"|[\[\]{}=,.\n]"
    r"|[^\"'#\[\]{}=,.\n]+"
    r"|[\"']"
)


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


def nesting(text: str, limit: int = MAX_NESTING) -> int:  # noqa: C901 - a scanner: one branch per kind of token
    """How many tables and arrays TOML ``text`` nests within one another, dotted keys counted
    (``[[part]]`` is 2, ``a.b.c = 1`` is 2, ``a = [[1]]`` is 2), read without parsing it: strings
    and comments do not count. For text that is not TOML the count may be off, and the parser
    refuses such text anyway. The scan stops once the count passes ``limit``."""
    deepest = 0
    base = 0  # the level of the table the statements go into, as the last header set it
    stack: list[tuple[str, int]] = []  # each open array and inline table: its bracket, its level
    header, double = 0, False  # the brackets open in a table header; whether it is [[...]]
    key, dots, key_dots = True, 0, 0  # whether a key comes next; its dots; the dots of the key a value has
    for m in _TOKEN.finditer(text):
        t = m.group()
        parent = stack[-1][1] if stack else base
        if t == "\n":
            if not stack:  # a statement ends here (an array goes on over lines)
                header, key, dots, key_dots = 0, True, 0, 0
            continue
        if header:
            if t == "[":
                header, double = header + 1, True
            elif t == ".":
                dots += 1
            elif t == "]":
                header -= 1
                if header == 0:
                    base, key, dots = dots + 1 + double, False, 0
                    deepest = max(deepest, base)
            continue
        if t in ("[", "{"):
            if t == "[" and key and not stack:
                header, double, dots = 1, False, 0
                continue
            stack.append((t, parent + key_dots + 1))
            deepest = max(deepest, stack[-1][1])
            key, dots, key_dots = t == "{", 0, 0
        elif t in ("]", "}"):
            if stack:
                stack.pop()
            key, dots, key_dots = False, 0, 0
        elif t == "=" and key:
            key, dots, key_dots = False, 0, dots
        elif t == ",":
            key, dots = bool(stack) and stack[-1][0] == "{", 0  # the next key of an inline table
        elif t == "." and key:
            dots += 1
            deepest = max(deepest, parent + dots)
        if deepest > limit:
            break
    return deepest


def _load(path: Path) -> dict:
    if not path.is_file():
        raise InvalidInputError(f"{path}: no such file (the system description)")
    try:
        with open(path, "rb") as f:
            raw = f.read(MAX_FILE_BYTES + 1)
    except OSError as e:
        raise InvalidInputError(f"{path}: cannot be read ({e.strerror or e})") from None
    if len(raw) > MAX_FILE_BYTES:
        raise InvalidInputError(
            f"{path}: a system file is at most {MAX_FILE_BYTES // 2**20} MiB ({MAX_FILE_BYTES:,} bytes); "
            "give repeated subsystems a count = N"
        )
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError as e:
        raise InvalidInputError(f"{path}: not valid TOML (not UTF-8: {e.reason} at byte {e.start})") from None
    if nesting(text) > MAX_NESTING:
        raise InvalidInputError(_too_deep(path))
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as e:
        raise InvalidInputError(f"{path}: not valid TOML ({e})") from None
    except RecursionError:  # the scan above refuses such a file first; never a traceback
        raise InvalidInputError(_too_deep(path)) from None
    except ValueError as e:  # an integer of more than 4,300 digits, which Python does not convert
        raise InvalidInputError(f"{path}: not valid TOML ({e})") from None


def _too_deep(path: Path) -> str:
    return (
        f"{path}: arrays, tables and dotted keys nest more than {MAX_NESTING} levels deep; "
        "a system file needs two ([[part]] and its keys)"
    )


def _short(value: object) -> str:
    """``repr(value)``, cut to 40 characters (a key or value quoted in a message)."""
    text = repr(value) if not isinstance(value, (dict, list)) else type(value).__name__  # no repr of a deep tree
    return text if len(text) <= 40 else text[:36] + "...'"


def _known_keys(path: Path, table: dict, known: tuple[str, ...], where: str) -> None:
    unknown = [k for k in table if k not in known]
    if unknown:
        raise InvalidInputError(f"{path}: unknown key {_short(unknown[0])} {where}; the keys are {', '.join(known)}")


def _text(where: str, key: str, value: str, limit: int = MAX_TEXT) -> str:
    if len(value) > limit:
        raise InvalidInputError(f"{where}: {key} has {len(value):,} characters; at most {limit:,}")
    return value


def _tables(path: Path, doc: dict, key: str, limit: int, what: str) -> list:
    """The [[key]] tables (an empty list where there are none), at most ``limit`` of them."""
    tables = doc.get(key, [])
    if not isinstance(tables, list):
        raise InvalidInputError(f"{path}: {key} must be [[{key}]] tables, got {type(tables).__name__}")
    if len(tables) > limit:
        raise InvalidInputError(f"{path}: {len(tables):,} [[{key}]] tables; a system file has at most {limit:,} {what}")
    return tables


def is_parts_file(path: Path) -> bool:
    """Whether a system file names parts ([[part]]) rather than listing subsystems."""
    return "part" in _load(path)


def read_parts_file(path: Path, *, x64: bool = False) -> PartsDescription:  # noqa: C901 - a validator: one check, and one message, per way a system file can be wrong
    """The [[part]] and [[connect]] tables of a system file; every problem is one InvalidInputError.

    Every number must stay finite in the compute dtype: float32, or float64 under ``x64``.
    """
    doc = _load(path)
    if "subsystem" in doc or "coupling" in doc:
        raise InvalidInputError(
            f"{path}: give [[part]] and [[connect]] tables, or [[subsystem]] and coupling, not both"
        )
    _known_keys(path, doc, ("part", "connect"), "at the top level of a system file of parts")
    tables = _tables(path, doc, "part", MAX_SUBSYSTEMS, "parts")
    connect = _tables(path, doc, "connect", MAX_CONNECTIONS, "connections")
    if not tables:
        raise InvalidInputError(f"{path}: needs at least one [[part]] table")
    entries = []
    for n, t in enumerate(tables, start=1):
        where = f"{path}: [[part]] number {n}"
        if not isinstance(t, dict) or not isinstance(t.get("name"), str):
            raise InvalidInputError(f'{where} needs name = "..."')
        _text(where, "its name", t["name"], MAX_NAME)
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
        unknown = sorted(set(t) - set(_PART_KEYS))
        if unknown:
            raise InvalidInputError(f"{where}: unknown key {_short(unknown[0])} (a part has name, spec, model, known)")
        model = None if model is None else _text(where, "model", model)
        entries.append(PartEntry(t["name"], _text(where, "spec", t["spec"]), model, known))
    connections = []
    for n, t in enumerate(connect, start=1):
        where = f"{path}: [[connect]] number {n}"
        if isinstance(t, dict):
            _known_keys(path, t, _CONNECT_KEYS, f"in [[connect]] number {n}")
        if not isinstance(t, dict) or not isinstance(t.get("a"), str) or not isinstance(t.get("b"), str):
            raise InvalidInputError(f'{where} needs a = "PART.COORDINATE" and b = "PART.COORDINATE"')
        a, b = (_text(where, k, t[k], 2 * MAX_NAME + 1) for k in ("a", "b"))
        gain = _gain(t.get("gain", 1.0), f"{path}: connection {a} ~ {b}", where, x64)
        connections.append(Connection(a, b, gain))
    try:
        parts = tuple(parse_subsystem(e.spec, dtype=compute_dtype(x64)) for e in entries)
        wiring = Wiring(tuple(e.name for e in entries), parts, tuple(connections))
    except InvalidInputError as e:
        raise InvalidInputError(f"{path}: {e}", param=e.params) from None
    return PartsDescription(entries, wiring)


def _gain(gain: object, label: str, where: str, x64: bool) -> float | None:
    """A [[connect]] table's gain: None for "fit", else a number finite in the compute dtype."""
    if gain == "fit":
        return None
    if isinstance(gain, bool) or not isinstance(gain, (int, float)):
        raise InvalidInputError(f'{where}: gain must be a number or "fit", got {_short(gain)}')
    try:
        value = float(gain)
    except OverflowError:  # an integer beyond float64's range
        value = math.inf if gain > 0 else -math.inf
    if not math.isfinite(value):
        raise InvalidInputError(f'{label} has a gain of {value}; give a finite number or "fit"')
    if beyond_range(value, x64) is not None:
        raise InvalidInputError(f"{label} has a gain of {value:g}, {range_text(x64)}", param="x64")
    return value


def read_system_file(path: Path, key: Literal["spec", "model"]) -> SystemDescription:
    """The subsystems' ``key`` entries ("spec" for simulate, "model" for compose) and C."""
    doc = _load(path)
    _known_keys(path, doc, ("subsystem", "coupling"), "at the top level of a system file")
    entries = _tables(path, doc, "subsystem", MAX_SUBSYSTEMS, "subsystems")
    if not entries:
        raise InvalidInputError(f"{path}: needs at least one [[subsystem]] table")
    counts = []
    for n, entry in enumerate(entries, start=1):
        where = f"{path}: [[subsystem]] number {n}"
        if isinstance(entry, dict):
            _known_keys(path, entry, _SUBSYSTEM_KEYS, f"in [[subsystem]] number {n}")
        if not isinstance(entry, dict) or not isinstance(entry.get(key), str):
            raise InvalidInputError(f'{where} needs {key} = "..."')
        _text(where, key, entry[key])
        count = entry.get("count", 1)
        if isinstance(count, bool) or not isinstance(count, int) or count < 1:
            raise InvalidInputError(f"{where} has count {_short(count)}; need an integer >= 1")
        counts.append(count)
    total = sum(counts)  # before a list is made of them
    if total > MAX_SUBSYSTEMS:
        raise InvalidInputError(_too_many(f"{path}: its counts", total, "a system file has"))
    items = [e[key] for e, c in zip(entries, counts) for _ in range(c)]
    C = doc.get("coupling")
    if len(items) == 1 and C is None:
        return SystemDescription(items, None)
    if C == "chain":
        return SystemDescription(items, chain_coupling(len(items), sparse=True))
    if not isinstance(C, str):
        raise InvalidInputError(f'{path}: coupling must be "chain" or the path of a .npy / .npz file')
    return SystemDescription(items, path.parent / _text(f"{path}: coupling", "its path", C))


def _too_many(what: str, total: int, who: str) -> str:
    return f"{what} give {total:,} subsystems; {who} at most {MAX_SUBSYSTEMS:,}"


_REPEAT = re.compile(r"\s*([0-9]+)\s*\*(.*)", re.S)


def expand_repeats(specs: list[str], source: Path | None = None) -> list[str]:
    """'9*spring-mass-damper:...' stands for nine copies; at most MAX_SUBSYSTEMS in all.

    ``source`` is the system file the specs come from (a problem is an InvalidInputError), or
    None for specs given as options (too many is a UsageError, of the ``subsystems`` parameter).
    """
    where = f"{source}: " if source is not None else ""
    repeats = []
    for spec in specs:
        m = _REPEAT.fullmatch(spec)
        if m is None:
            repeats.append((1, spec))
            continue
        digits = m.group(1).lstrip("0") or "0"
        count = int(digits) if len(digits) <= 9 else MAX_SUBSYSTEMS + 1  # no int() of a thousand digits
        if count < 1:
            raise InvalidInputError(f"{where}repeat count in {_short(spec)} must be >= 1")
        repeats.append((count, m.group(2)))
    total = sum(c for c, _ in repeats)
    if total > MAX_SUBSYSTEMS:
        if source is not None:
            raise InvalidInputError(_too_many(f"{source}: its counts and N*SPEC repeats", total, "a system file has"))
        raise UsageError(
            f"subsystems: {total:,} in all (N*SPEC repeats included); a system has at most {MAX_SUBSYSTEMS:,}",
            param="subsystems",
        )
    return [spec for count, spec in repeats for _ in range(count)]

"""The store's verbs: list, show, verify, gc, name, unname, export, import."""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

from ..errors import InvalidInputError, ReferenceNotFoundError, StoreDamagedError
from ..io.atomic import write_bytes_atomic
from ..io.bundle import bundle_bytes, import_bundle, read_bundle
from ..io.models import Collected, ObjectHeader, collect_garbage, object_header, read_header
from ..io.paths import refuse_paths_inside
from ..io.store import Store, StorePath, check_name, open_store
from ..models import LEGACY_CONFIG
from ..report import Reporter


@dataclasses.dataclass(frozen=True)
class Listing:
    root: Path
    rows: list[dict]


def list_objects(store: StorePath = None) -> Listing:
    """One row per object: hash, kind, names, dimensions; a submodel's seed, test error and energy check."""
    st = open_store(store)
    names: dict[str, list[str]] = {}
    for n, d in st.refs().items():
        names.setdefault(d, []).append(n)
    rows = []
    for d in st.list_objects():
        try:
            header = object_header(st, d)
        except StoreDamagedError:
            rows.append({"hash": d, "kind": "DAMAGED", "names": names.get(d, [])})
            continue
        h = header.raw
        row = {"hash": d, "kind": header.kind, "names": names.get(d, [])}
        if header.kind == "phnn":
            row["state_dim"], row["control_dim"] = h["config"]["state_dim"], h["config"]["control_dim"]
            losses = h["provenance"].get("losses", {})
            row["test_one_step_error"] = losses.get("test_one_step_error")
            # With hidden coordinates: the held-out records simulated whole (no one-step error).
            row["test_simulation_rms"] = losses.get("test_simulation_rms")
            row["seed"] = h["provenance"].get("training", {}).get("seed")
            # Kept of train --restarts N: how many seeds it was chosen from (by validation error).
            row["restarts"] = len(h["provenance"].get("restarts", {}).get("seeds", [])) or None
            row["free_directions"] = h["provenance"].get("identifiability", {}).get("free_directions")
        elif header.kind == "known":
            row["system"] = h["system"]
        elif header.kind == "ensemble":
            row["members"] = len(h["members"])
            row["member_kind"] = _member_kind(st, h["members"])
            calibration = h.get("calibration")
            row["calibrated"] = calibration is not None
            if calibration is not None:
                row["coverage_before"] = calibration.get("coverage_before")
                row["coverage_after"] = calibration.get("coverage_after")
        else:
            row["state_dim"] = h["coupling"]["shape"][0]
            row["submodels"] = len(h["submodels"])
            if "parts" in h.get("provenance", {}):
                row["parts"] = [p["name"] for p in h["provenance"]["parts"]]
        rows.append(row)
    return Listing(st.root, rows)


def _member_kind(st, members: list[str]) -> str:
    try:
        return str(object_header(st, members[0]).kind) if members else "none"
    except StoreDamagedError:
        return "DAMAGED"


@dataclasses.dataclass(frozen=True)
class Shown:
    hash: str
    header: dict
    energy: str | None  # for a submodel: where R acts, the form of H, the identifiability verdict


def show(ref: str, store: StorePath = None) -> Shown:
    """An object's header (architecture, provenance, coupling)."""
    st = open_store(store)
    d = st.resolve(ref)
    header = read_header(st, d)
    return Shown(d, header, describe_energy_model(header) if ObjectHeader.of(header).kind == "phnn" else None)


def describe_energy_model(header: dict) -> str:
    """One line: where R acts, the form of H, and the recorded identifiability check."""
    c = {**LEGACY_CONFIG, **header["config"]}
    names = header.get("provenance", {}).get("coordinates")
    line = (
        f"R: {c['dissipation']} on {_named(c['dissipation_on'], names)}"
        f"{' (diagonal)' if c['dissipation_diagonal'] else ''}; "
        f"H: {c['hamiltonian']}; G on {_named(c['input_on'], names)}"
    )
    general = c.get("structure") == "general"
    if general:  # recorded only for it: the lines of other models stay as they were
        line = "J: general, S(x) - S(x)^T learned; " + line
    overflow = header.get("provenance", {}).get("overflow")
    if overflow is not None:
        i = overflow["coordinate"]
        named = f" ({names[i]})" if names and i < len(names) else ""
        line += f"; overflow of {i}{named} at {overflow['level']:.4g}, gate {overflow['width']:.3g} wide"
    if names:
        line = f"coordinates {', '.join(names)}; " + line
    ident = header.get("provenance", {}).get("identifiability")
    if ident is None:
        return line + "; identifiability not checked (trained before phctl checked it)"
    if c.get("hidden"):  # docs/hidden.md: the hidden coordinates are identified up to a change of coordinates
        return line + (
            f"; {c['hidden']} hidden coordinate(s), each start estimated from {c['hidden_samples']} samples; "
            "identifiability not checked"
        )
    if ident["free_directions"] == 0:
        return line + "; energy identifiable to first order"
    advice = (
        "with J learned no narrower R or H pins it; see docs/general.md"
        if general
        else "retrain with --dissipation-on momenta, --dissipation-diagonal or --hamiltonian separable"
    )
    return line + f"; energy NOT identifiable: {ident['free_directions']} free direction(s) at first order ({advice})"


def _named(coordinates: str, names: list[str] | None) -> str:
    """A config's indices '1,3' followed by the coordinates' names, where the model records them."""
    if not names or coordinates in ("all", "momenta", ""):
        return coordinates
    try:
        return f"{coordinates} ({', '.join(names[int(i)] for i in coordinates.split(','))})"
    except (ValueError, IndexError):
        return coordinates


@dataclasses.dataclass(frozen=True)
class Verified:
    root: Path
    problems: list[str]
    objects: int
    names: int


def verify(store: StorePath = None) -> Verified:
    """Re-hash every object and check every name (the caller decides what damage means)."""
    st = open_store(store)
    problems = st.verify()
    return Verified(st.root, problems, len(st.list_objects()), len(st.refs()))


def gc(store: StorePath = None, *, dry_run: bool = False) -> Collected:
    """Delete objects no name reaches, directly or through composites and ensembles.

    Returns their hashes, and the links found in the store: damage, left untouched.
    """
    return collect_garbage(open_store(store), dry_run=dry_run)


def note_moves(st: Store, report: Reporter) -> None:
    """A note for each name the command moved from one object to another (``Store.moved``)."""
    for moved, before, after in st.moved:
        report.note(f"moved name {moved} from {before[:12]} to {after[:12]}")


def name(ref: str, new_name: str, store: StorePath = None) -> tuple[str, str | None]:
    """Name an object (an existing name moves); returns (its hash, the hash the name had before)."""
    check_name(new_name)
    st = open_store(store)
    st.resolve(ref)  # an unknown ref fails here, before the lock would create a missing store
    with st.lock():
        digest = st.resolve(ref)
        before = st.set_ref(new_name, digest)
    return digest, before


def unname(names: list[str], store: StorePath = None) -> int:
    """Delete names, all or none; their objects stay until gc. Returns how many were deleted."""
    st = open_store(store)

    def check_all_exist():
        unknown = [n for n in names if n not in st.refs()]
        if unknown:
            raise ReferenceNotFoundError(f"no name {unknown[0]!r} in store {st.root}; see 'phctl store ls'")

    check_all_exist()  # before the lock would create a missing store
    with st.lock():
        check_all_exist()
        for n in dict.fromkeys(names):
            st.remove_ref(n)
    return len(set(names))


def export(refs: list[str], out: str | os.PathLike, store: StorePath = None) -> tuple[list[str], dict[str, str]]:
    """Write objects, what they use and the names given into one bundle; returns (hashes, names)."""
    st = open_store(store)
    _refuse_store_files({"out": out}, st)  # the objects it reads, and the names
    for r in refs:  # an unknown ref fails here, before the lock would create a missing store
        st.resolve(r)
    with st.lock():  # gc waits, so nothing is deleted between resolving and reading
        digests = [st.resolve(r) for r in refs]
        current = st.refs()
        names = {r: d for r, d in zip(refs, digests) if current.get(r) == d}  # the refs given by name
        data = bundle_bytes(st, digests, names)
    write_bytes_atomic(out, data)
    return digests, names


def _refuse_store_files(paths, st) -> None:
    """A bundle is never one of the store's objects or names, nor its lock."""
    refuse_paths_inside(paths, f"store {st.root}", [st.objects, st.refs_dir, st.root / "lock"])


@dataclasses.dataclass(frozen=True)
class Imported:
    root: Path
    objects: list[str]
    names: dict[str, str]
    new: int


def import_(bundle: str | os.PathLike, store: StorePath = None, *, force: bool = False) -> Imported:
    """Add a bundle's objects and names, after checking every object against its hash."""
    bundle = Path(bundle)
    st = open_store(store)
    _refuse_store_files({"BUNDLE.tar": bundle}, st)  # the objects and names it writes
    try:
        data = bundle.read_bytes()
    except OSError as e:
        raise InvalidInputError(f"cannot read {bundle}: {e.strerror or e}") from None
    objects, names = read_bundle(data, str(bundle))
    new = import_bundle(st, objects, names, force=force)
    return Imported(st.root, list(objects), names, new)

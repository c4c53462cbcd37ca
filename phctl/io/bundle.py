"""Bundles: store objects and names in one file, to move models between stores and machines.

A bundle is a tar archive read and written in memory, never extracted by path:

    phctl-bundle.json         {"format": "phctl-bundle", "format_version": 1,
                               "objects": [hash, ...], "names": {name: hash}}
    objects/<2 hex>/<62 hex>  each object's bytes, as in a store

It holds the objects asked for and everything they reach (a composite's
submodels), so it can be imported into an empty store. Reading checks every
object against its hash and its header, that the bundle is complete and that its
names point into it; importing writes nothing unless all of that holds.
"""

from __future__ import annotations

import io
import json
import re
import tarfile

from .._runtime.digest import content_hash
from ..errors import InvalidInputError, StoreDamagedError, VersionError
from .models import decode, reachable, read_header, references
from .store import Store, check_name

FORMAT = "phctl-bundle"
FORMAT_VERSION = 1
MANIFEST = "phctl-bundle.json"
_HASH = re.compile(r"[0-9a-f]{64}")


def bundle_bytes(store: Store, digests: list[str], names: dict[str, str]) -> bytes:
    """A bundle of ``digests``, everything they reach, and ``names`` (name -> hash among them)."""
    objects = sorted(reachable(store, digests))
    for d in objects:
        header = read_header(store, d)  # a damaged object is refused here, not shipped
        gone = [s for s in references(header) if s not in objects]
        if gone:
            raise StoreDamagedError(
                f"composite {d[:12]} uses submodel {gone[0][:12]}, which is missing from "
                f"{store.root}; run 'phctl store verify'"
            )
    manifest = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "objects": objects,
        "names": dict(sorted(names.items())),
    }
    out = io.BytesIO()
    with tarfile.open(fileobj=out, mode="w", format=tarfile.PAX_FORMAT) as tar:
        _add(tar, MANIFEST, json.dumps(manifest, indent=1, sort_keys=True).encode() + b"\n")
        for d in objects:
            _add(tar, f"objects/{d[:2]}/{d[2:]}", store.get(d))
    return out.getvalue()


def _add(tar: tarfile.TarFile, name: str, data: bytes) -> None:
    info = tarfile.TarInfo(name)
    info.size, info.mode = len(data), 0o444  # mtime 0: the same objects give the same bundle
    tar.addfile(info, io.BytesIO(data))


def read_bundle(data: bytes, source: str) -> tuple[dict[str, bytes], dict[str, str]]:  # noqa: C901 - a validator: one check, and one message, per way a bundle can be wrong
    """(hash -> object bytes, name -> hash) of a bundle, checked as the module docstring says."""

    def bad(why: str) -> InvalidInputError:
        return InvalidInputError(f"{source} is not a usable phctl bundle: {why}")

    try:
        with tarfile.open(fileobj=io.BytesIO(data), mode="r:") as tar:
            members = {m.name: m for m in tar.getmembers() if m.isfile()}
            if MANIFEST not in members:
                raise bad(f"it has no {MANIFEST}")
            files: dict[str, bytes] = {}
            for name, m in members.items():
                if m.size > len(data) or m.issparse():  # a sparse member would expand past what the file holds
                    raise bad(f"member {name!r} claims {m.size} bytes, more than the bundle holds")
                fileobj = tar.extractfile(m)
                assert fileobj is not None  # a regular file's member always extracts
                files[name] = fileobj.read()
    except (tarfile.TarError, EOFError, OSError) as e:
        raise bad(f"not a readable tar archive ({e})") from None
    read = _manifest(files[MANIFEST])
    if read is None:
        raise bad(f"{MANIFEST} is not a phctl bundle manifest")
    version, hashes, names = read
    if version > FORMAT_VERSION:
        raise VersionError(
            f"{source} has bundle format version {version}, newer than this phctl reads "
            f"({FORMAT_VERSION}); upgrade phctl"
        )
    objects = {}
    for d in hashes:
        if not isinstance(d, str) or not _HASH.fullmatch(d):
            raise bad(f"{MANIFEST} lists {d!r}, which is not an object hash")
        body = files.get(f"objects/{d[:2]}/{d[2:]}")
        if body is None:
            raise bad(f"object {d[:12]} is listed but missing")
        if content_hash(body) != d:
            raise bad(f"object {d[:12]} does not match its hash (damaged)")
        try:
            header, _ = decode(body, d)  # a newer object format: VersionError, exit 7
        except StoreDamagedError as e:
            raise bad(str(e)) from None
        missing = [s for s in references(header) if s not in hashes]
        if missing:
            raise bad(f"{header.get('kind')} {d[:12]} needs object {missing[0][:12]}, which the bundle lacks")
        objects[d] = body
    for name, d in names.items():
        try:
            check_name(name)
        except InvalidInputError:
            raise bad(f"it names an object {name!r}, which is not a valid name") from None
        if not isinstance(d, str) or d not in objects:
            raise bad(f"name {name!r} points at an object the bundle lacks")
    return objects, names


def _manifest(raw: bytes) -> tuple[int, list, dict] | None:
    """(format version, object hashes, names) of a manifest, or None if it is not one."""
    try:
        manifest = json.loads(raw)
    except (ValueError, RecursionError):
        return None
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT:
        return None
    version, hashes, names = manifest.get("format_version"), manifest.get("objects"), manifest.get("names")
    if not isinstance(version, int) or isinstance(version, bool) or version < 1:
        return None
    if not isinstance(hashes, list) or not isinstance(names, dict):
        return None
    return version, hashes, names


def import_bundle(store: Store, objects: dict[str, bytes], names: dict[str, str], *, force: bool = False) -> int:
    """Write a read bundle's objects, then its names, under the store's writer lock; how many
    objects were new. A name that already names another object is refused, before anything
    is written, unless ``force`` moves it."""
    with store.lock():
        current = store.refs()
        clash = [n for n, d in names.items() if current.get(n, d) != d]
        if clash and not force:
            raise InvalidInputError(
                f"name {clash[0]!r} already names another object ({current[clash[0]][:12]}) in {store.root}; "
                "pass --force to move it to the bundle's"
            )
        new = sum(not store.path_of(d).exists() for d in objects)
        for body in objects.values():
            store.put(body)
        for name, d in names.items():
            store.set_ref(name, d)
    return new

"""A content-addressed object store, laid out like git's loose objects.

    <store>/objects/<first 2 hex>/<remaining 62 hex>   object bytes, named by their sha256
    <store>/refs/<name>                                 a name: one line holding a full hash

Objects are written to a temporary file in their directory and renamed into place,
made read-only, and verified against their name whenever they are read. Refs are
replaced atomically the same way, so a reader sees the old or the new hash.

Concurrency: a command that writes holds a shared lock on ``<store>/lock`` from
the moment it reads what it builds on until its last object and name are written;
``gc`` holds the exclusive lock, so it never deletes an object that a running
command has written and is about to name. The locks are ``flock``s, which the
kernel releases when a process dies, even by ``kill -9``.
"""

from __future__ import annotations

import contextlib
import fcntl
import hashlib
import os
import re
from pathlib import Path

from ..errors import InvalidInputError, ReferenceNotFoundError, StoreDamagedError, WriteFailedError
from .atomic import write_bytes_atomic

_HEX = re.compile(r"[0-9a-f]{4,64}")
_NAME = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]{0,127}")  # used with fullmatch only


def default_store_path(explicit: str | os.PathLike | None = None) -> Path:
    """--store DIR, else $PHCTL_STORE, else ./.phctl."""
    return Path(explicit or os.environ.get("PHCTL_STORE") or ".phctl")


def check_name(name: str) -> str:
    if not _NAME.fullmatch(name) or name.endswith(".tmp"):
        raise InvalidInputError(
            f"invalid name {name!r}: use letters, digits, '.', '_' or '-', starting with a letter or digit"
        )
    return name


class Store:
    def __init__(self, root: str | os.PathLike):
        self.root = Path(root)
        self.objects = self.root / "objects"
        self.refs_dir = self.root / "refs"

    # ---- objects -------------------------------------------------------
    def path_of(self, digest: str) -> Path:
        return self.objects / digest[:2] / digest[2:]

    def put(self, data: bytes) -> str:
        digest = hashlib.sha256(data).hexdigest()
        path = self.path_of(digest)
        if path.exists() and self._intact(digest):
            return digest
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            if path.exists():  # damaged: replace it with the good bytes
                os.chmod(path, 0o644)
        except OSError as e:
            raise WriteFailedError(f"cannot write to store {self.root}: {e.strerror or e}") from None
        write_bytes_atomic(path, data, mode=0o444)
        return digest

    @contextlib.contextmanager
    def lock(self, *, exclusive: bool = False):
        """Shared for writers, exclusive for gc (see the module docstring).

        A store that does not exist yet is created, so that its first writer is locked too.
        """
        try:
            self.root.mkdir(parents=True, exist_ok=True)
            fd = os.open(self.root / "lock", os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as e:
            raise WriteFailedError(f"cannot write to store {self.root}: {e.strerror or e}") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX if exclusive else fcntl.LOCK_SH)
            yield self
        finally:
            os.close(fd)

    def get(self, digest: str) -> bytes:
        path = self.path_of(digest)
        try:
            data = path.read_bytes()
        except FileNotFoundError:
            raise StoreDamagedError(
                f"object {digest[:12]} is missing from store {self.root}; run 'phctl store verify'"
            ) from None
        except OSError as e:
            raise StoreDamagedError(f"cannot read object {digest[:12]}: {e.strerror or e}") from None
        if hashlib.sha256(data).hexdigest() != digest:
            raise StoreDamagedError(
                f"object {digest[:12]} in {self.root} no longer matches its hash (damaged on disk); "
                "retrain or restore it, then run 'phctl store verify'"
            )
        return data

    def _intact(self, digest: str) -> bool:
        try:
            return hashlib.sha256(self.path_of(digest).read_bytes()).hexdigest() == digest
        except OSError:
            return False

    def list_objects(self) -> list[str]:
        if not self.objects.is_dir():
            return []
        out = []
        for sub in sorted(self.objects.iterdir()):
            if sub.is_dir() and len(sub.name) == 2:
                out.extend(
                    sub.name + p.name for p in sorted(sub.iterdir()) if len(p.name) == 62 and not p.name.startswith(".")
                )
        return out

    # ---- refs ----------------------------------------------------------
    def set_ref(self, name: str, digest: str) -> None:
        check_name(name)
        try:
            self.refs_dir.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise WriteFailedError(f"cannot write to store {self.root}: {e.strerror or e}") from None
        write_bytes_atomic(self.refs_dir / name, (digest + "\n").encode())

    def remove_ref(self, name: str) -> None:
        """Delete a name (its object stays until ``gc`` finds nothing else reaches it)."""
        try:
            (self.refs_dir / check_name(name)).unlink()
        except FileNotFoundError:
            raise ReferenceNotFoundError(f"no name {name!r} in store {self.root}; see 'phctl store ls'") from None
        except OSError as e:
            raise WriteFailedError(f"cannot write to store {self.root}: {e.strerror or e}") from None

    def refs(self) -> dict[str, str]:
        if not self.refs_dir.is_dir():
            return {}
        out = {}
        for p in sorted(self.refs_dir.iterdir()):
            if p.is_file() and _NAME.fullmatch(p.name) and not p.name.startswith("."):
                out[p.name] = p.read_text().strip()
        return out

    def resolve(self, ref: str) -> str:
        """A name, a full hash or an unambiguous hash prefix (>= 4 hex digits) -> full hash."""
        if _NAME.fullmatch(ref) and (self.refs_dir / ref).is_file():
            digest = (self.refs_dir / ref).read_text().strip()
            if not re.fullmatch(r"[0-9a-f]{64}", digest):
                raise StoreDamagedError(f"name {ref!r} in {self.root} holds no valid hash; re-create it with --name")
            return digest
        low = ref.lower()
        if _HEX.fullmatch(low):
            matches = [h for h in self._objects_with_prefix(low)]
            if len(matches) == 1:
                return matches[0]
            if len(matches) > 1:
                shown = ", ".join(m[:12] for m in matches[:4])
                raise ReferenceNotFoundError(f"hash prefix {ref!r} is ambiguous ({shown}...); give more digits")
        raise ReferenceNotFoundError(
            f"no model named or hashed {ref!r} in store {self.root}; see 'phctl store ls' "
            "(or set --store / PHCTL_STORE)"
        )

    def _objects_with_prefix(self, prefix: str) -> list[str]:
        sub = self.objects / prefix[:2]
        if len(prefix) < 2 or not sub.is_dir():
            return []
        rest = prefix[2:]
        return [prefix[:2] + p.name for p in sorted(sub.iterdir()) if p.name.startswith(rest) and len(p.name) == 62]

    # ---- maintenance ---------------------------------------------------
    def verify(self) -> list[str]:
        """Re-hash every object and check every ref; return one line per problem."""
        problems = []
        for digest in self.list_objects():
            if not self._intact(digest):
                problems.append(f"object {digest} does not match its hash")
        for name, digest in self.refs().items():
            if not re.fullmatch(r"[0-9a-f]{64}", digest):
                problems.append(f"ref {name} holds no valid hash")
            elif not self.path_of(digest).exists():
                problems.append(f"ref {name} points to missing object {digest}")
        return problems

    def temporaries(self) -> list[Path]:
        """Leftover temporary files of writers that died mid-write."""
        out = []
        for d in (self.objects, self.refs_dir, self.root / "checkpoints"):
            if d.is_dir():
                out.extend(p for p in d.rglob(".*.tmp") if p.is_file())
        return out

    def remove(self, digest: str) -> None:
        path = self.path_of(digest)
        path.unlink()
        try:
            path.parent.rmdir()
        except OSError:
            pass


StorePath = str | os.PathLike | Store | None  # a store's directory, a Store, or None for the default


def open_store(store: StorePath) -> Store:
    """A Store from a path (None: ``$PHCTL_STORE``, else ``./.phctl``), or the Store given."""
    return store if isinstance(store, Store) else Store(default_store_path(store))

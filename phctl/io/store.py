"""A content-addressed object store, laid out like git's loose objects.

    <store>/objects/<first 2 hex>/<remaining 62 hex>   object bytes, named by their sha256
    <store>/refs/<name>                                 a name: one line holding a full hash

Objects are written to a temporary file in their directory and renamed into place,
made read-only, and verified against their name whenever they are read. Refs are
replaced atomically the same way, so a reader sees the old or the new hash.

Nothing outside the root: every path the store reads, writes or deletes lies in its
root's own directories, and none of the entries under the root is a symbolic link.
A link planted in ``objects/``, ``refs/`` or a temporary-file area is damage: it is
never followed (a read, write or delete through it would act outside the store),
``verify`` reports it, and ``gc`` leaves it where it is and exits 5. The root
itself may be a link (a store kept on another disk).

Concurrency: a command that writes holds a shared lock on ``<store>/lock`` from
the moment it reads what it builds on until its last object and name are written;
``gc`` holds the exclusive lock, so it never deletes an object that a running
command has written and is about to name. The locks are ``flock``s, which the
kernel releases when a process dies, even by ``kill -9``.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
import re
import stat
from pathlib import Path

from .._runtime.digest import content_hash
from ..errors import InvalidInputError, ReferenceNotFoundError, StoreDamagedError, WriteFailedError
from .atomic import write_bytes_atomic

_HEX = re.compile(r"[0-9a-f]{4,64}")
_DIGEST = re.compile(r"[0-9a-f]{64}")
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


def _link_damage(path: Path) -> StoreDamagedError:
    return StoreDamagedError(
        f"{path} is a symbolic link, which a store never holds; phctl does not follow it: "
        "remove the link, then run 'phctl store verify'"
    )


class Store:
    def __init__(self, root: str | os.PathLike):
        self.root = Path(root)
        self.objects = self.root / "objects"
        self.refs_dir = self.root / "refs"
        self.moved: list[tuple[str, str, str]] = []  # (name, old hash, new hash) of each name this moved

    # ---- paths ---------------------------------------------------------
    def inside(self, path: Path) -> Path:
        """``path`` (under the root), after checking that no entry from the root down to it is a link.

        Raises StoreDamagedError for a link: whatever it points to, inside the store or
        outside, is not read, written or deleted through it.
        """
        here = self.root
        for part in path.relative_to(self.root).parts:
            if part in ("", ".", ".."):
                raise StoreDamagedError(f"{path} is not a path inside store {self.root}")
            here = here / part
            if here.is_symlink():
                raise _link_damage(here)
        return path

    def path_of(self, digest: str) -> Path:
        if not _DIGEST.fullmatch(digest):
            raise StoreDamagedError(f"{digest!r} is not an object hash (64 hex digits) in store {self.root}")
        return self.inside(self.objects / digest[:2] / digest[2:])

    def has(self, digest: str) -> bool:
        """Whether the object is present (a link in its place counts as damage, not as present)."""
        return self.path_of(digest).is_file()

    # ---- objects -------------------------------------------------------
    def put(self, data: bytes) -> str:
        digest = content_hash(data)
        path = self.path_of(digest)
        if path.exists() and self._intact(digest):
            return digest
        try:
            path.parent.mkdir(parents=True, exist_ok=True)
            self.inside(path)  # a link made between the check above and the mkdir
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
            fd = os.open(self.root / "lock", os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW, 0o644)
        except OSError as e:
            if (self.root / "lock").is_symlink():
                raise _link_damage(self.root / "lock") from None
            raise WriteFailedError(f"cannot write to store {self.root}: {e.strerror or e}") from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX if exclusive else fcntl.LOCK_SH)
            yield self
        finally:
            os.close(fd)

    def get(self, digest: str) -> bytes:
        path = self.path_of(digest)
        try:
            data = _read_regular(path)
        except FileNotFoundError:
            raise StoreDamagedError(
                f"object {digest[:12]} is missing from store {self.root}; run 'phctl store verify'"
            ) from None
        except OSError as e:
            raise StoreDamagedError(f"cannot read object {digest[:12]}: {e.strerror or e}") from None
        if content_hash(data) != digest:
            raise StoreDamagedError(
                f"object {digest[:12]} in {self.root} no longer matches its hash (damaged on disk); "
                "retrain or restore it, then run 'phctl store verify'"
            )
        return data

    def _intact(self, digest: str) -> bool:
        try:
            return content_hash(_read_regular(self.path_of(digest))) == digest
        except (OSError, StoreDamagedError):
            return False

    def list_objects(self) -> list[str]:
        """Every object present: a regular file named by its hash (links are damage, see ``links``)."""
        if not self._real_dir(self.objects):
            return []
        out = []
        for sub in sorted(self.objects.iterdir()):
            if len(sub.name) == 2 and self._real_dir(sub):
                out.extend(
                    sub.name + p.name
                    for p in sorted(sub.iterdir())
                    if _DIGEST.fullmatch(sub.name + p.name) and not p.is_symlink() and p.is_file()
                )
        return out

    def links(self) -> list[Path]:
        """Every symbolic link where the store keeps its own entries (each one damage)."""
        areas = (self.objects, self.refs_dir, self.root / "checkpoints")
        found = [p for p in (*areas, self.root / "lock") if p.is_symlink()]
        for d in areas:
            if self._real_dir(d):  # rglob lists a linked directory without walking into it
                found += [p for p in d.rglob("*") if p.is_symlink()]
        return sorted(found)

    @staticmethod
    def _real_dir(path: Path) -> bool:
        return path.is_dir() and not path.is_symlink()

    # ---- refs ----------------------------------------------------------
    def set_ref(self, name: str, digest: str) -> str | None:
        """Point a name at an object; returns the hash it held before (None: a new name).

        Reading the old hash and writing the new one happen under an exclusive lock on
        ``refs/``, so of two writers of one name the later one sees what the earlier wrote.
        A name that moved to another object is also recorded in ``self.moved``.
        """
        check_name(name)
        try:
            self.refs_dir.mkdir(parents=True, exist_ok=True)
        except OSError as e:
            raise WriteFailedError(f"cannot write to store {self.root}: {e.strerror or e}") from None
        path = self.inside(self.refs_dir / name)
        fd = os.open(self.refs_dir, os.O_RDONLY | os.O_DIRECTORY | os.O_NOFOLLOW)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX)
            before = _read_ref(path) if path.is_file() else None
            write_bytes_atomic(path, (digest + "\n").encode())
        finally:
            os.close(fd)
        if before is not None and before != digest:
            self.moved.append((name, before, digest))
        return before

    def remove_ref(self, name: str) -> None:
        """Delete a name (its object stays until ``gc`` finds nothing else reaches it)."""
        try:
            self.inside(self.refs_dir / check_name(name)).unlink()
        except FileNotFoundError:
            raise ReferenceNotFoundError(f"no name {name!r} in store {self.root}; see 'phctl store ls'") from None
        except OSError as e:
            raise WriteFailedError(f"cannot write to store {self.root}: {e.strerror or e}") from None

    def refs(self) -> dict[str, str]:
        """Every name and the text it holds (a link in refs/ is damage: not read, see ``links``)."""
        if not self._real_dir(self.refs_dir):
            return {}
        out = {}
        for p in sorted(self.refs_dir.iterdir()):
            if not p.is_symlink() and p.is_file() and _NAME.fullmatch(p.name) and not p.name.endswith(".tmp"):
                out[p.name] = _read_ref(p)
        return out

    def resolve(self, ref: str) -> str:
        """A name, a full hash or an unambiguous hash prefix (>= 4 hex digits) -> full hash."""
        if _NAME.fullmatch(ref) and self.inside(self.refs_dir / ref).is_file():
            digest = _read_ref(self.refs_dir / ref)
            if not _DIGEST.fullmatch(digest):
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
        if len(prefix) < 2:
            return []
        sub = self.inside(self.objects / prefix[:2])
        if not sub.is_dir():
            return []
        rest = prefix[2:]
        return [prefix[:2] + p.name for p in sorted(sub.iterdir()) if p.name.startswith(rest) and len(p.name) == 62]

    # ---- maintenance ---------------------------------------------------
    def verify(self) -> list[str]:
        """Re-hash every object and check every ref; return one line per problem."""
        problems = [f"{p} is a symbolic link (never followed; remove it)" for p in self.links()]
        for digest in self.list_objects():
            if not self._intact(digest):
                problems.append(f"object {digest} does not match its hash")
        for name, digest in self.refs().items():
            if not _DIGEST.fullmatch(digest):
                problems.append(f"ref {name} holds no valid hash")
            elif not self._present(digest):
                problems.append(f"ref {name} points to missing object {digest}")
        return problems

    def _present(self, digest: str) -> bool:
        try:
            return self.has(digest)
        except StoreDamagedError:
            return False

    def temporaries(self) -> list[Path]:
        """Leftover temporary files of writers that died mid-write (regular files; links are damage)."""
        out = []
        for d in (self.objects, self.refs_dir, self.root / "checkpoints"):
            if self._real_dir(d):
                out.extend(p for p in d.rglob(".*.tmp") if not p.is_symlink() and p.is_file() and self._unlinked(p))
        return out

    def _unlinked(self, path: Path) -> bool:
        try:
            self.inside(path)
        except StoreDamagedError:
            return False
        return True

    def remove(self, digest: str) -> None:
        """Delete an object's file, never through a link (see ``unlink``)."""
        path = self.path_of(digest)
        self.unlink(path)
        with contextlib.suppress(OSError):
            path.parent.rmdir()

    def unlink(self, path: Path) -> None:
        """Delete a regular file under the root.

        Each directory from the root down is opened without following links, and the
        file is deleted relative to the last one, so a link swapped in after the checks
        cannot redirect the delete outside the store.
        """
        parts = path.relative_to(self.root).parts
        fd = os.open(self.root, os.O_RDONLY | os.O_DIRECTORY)
        try:
            for part in parts[:-1]:
                try:
                    inner = os.open(part, os.O_RDONLY | os.O_DIRECTORY | os.O_NOFOLLOW, dir_fd=fd)
                except OSError as e:
                    if e.errno in (errno.ELOOP, errno.ENOTDIR):
                        raise _link_damage(self.root.joinpath(*parts[: parts.index(part) + 1])) from None
                    raise
                os.close(fd)
                fd = inner
            mode = os.stat(parts[-1], dir_fd=fd, follow_symlinks=False).st_mode
            if not stat.S_ISREG(mode):
                raise _link_damage(path) if stat.S_ISLNK(mode) else StoreDamagedError(f"{path} is not a regular file")
            os.unlink(parts[-1], dir_fd=fd)
        finally:
            os.close(fd)


def _read_regular(path: Path) -> bytes:
    """A file's bytes, refusing a link or anything but a regular file (a fifo or device would hang)."""
    fd = os.open(path, os.O_RDONLY | os.O_NOFOLLOW | os.O_NONBLOCK)
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):
            raise StoreDamagedError(f"{path} is not a regular file; remove it, then run 'phctl store verify'")
        with os.fdopen(fd, "rb", closefd=False) as f:
            return f.read()
    finally:
        os.close(fd)


def _read_ref(path: Path) -> str:
    try:
        return _read_regular(path)[:256].decode("ascii", "replace").strip()
    except OSError as e:
        if path.is_symlink():
            raise _link_damage(path) from None
        raise StoreDamagedError(f"cannot read name {path.name}: {e.strerror or e}") from None


StorePath = str | os.PathLike | Store | None  # a store's directory, a Store, or None for the default


def open_store(store: StorePath) -> Store:
    """A Store from a path (None: ``$PHCTL_STORE``, else ``./.phctl``), or the Store given."""
    return store if isinstance(store, Store) else Store(default_store_path(store))

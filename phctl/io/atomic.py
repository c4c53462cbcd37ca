"""Write a file so that readers see the old file, or the whole new one, never a part."""

from __future__ import annotations

import contextlib
import os
import tempfile
from pathlib import Path

from ..errors import WriteFailedError
from .paths import output_directory


@contextlib.contextmanager
def atomic_path(path: str | os.PathLike, *, mode: int = 0o644):
    """Yield a temporary path beside ``path``; on success fsync and rename it into place.

    On any exception the temporary file is removed and ``path`` is untouched; an
    OSError (disk full, read-only file system, permissions) becomes WriteFailedError, and
    so does a directory that does not exist. A process killed mid-write leaves only a
    hidden ``.NAME.*.tmp`` file, which no reader takes for the output (and ``phctl store
    gc`` removes inside a store).
    """
    path = Path(path)
    parent = output_directory(path)  # none: WriteFailedError
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=parent)
    except OSError as e:
        raise WriteFailedError(f"cannot write {path}: {e.strerror or e}") from None
    os.close(fd)
    try:
        yield tmp
        with open(tmp, "rb+") as f:
            os.fsync(f.fileno())
        os.chmod(tmp, mode)
        os.replace(tmp, path)
    except BaseException as e:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        if isinstance(e, OSError):
            raise WriteFailedError(f"cannot write {path}: {e.strerror or e}; nothing was written") from None
        raise


def write_bytes_atomic(path: str | os.PathLike, data: bytes, *, mode: int = 0o644) -> None:
    with atomic_path(path, mode=mode) as tmp:
        with open(tmp, "wb") as f:
            f.write(data)

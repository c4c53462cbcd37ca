"""Where a command's outputs may go: never onto one of its inputs, nor onto one another.

Every command that writes a file calls :func:`refuse_overwriting_inputs` with its outputs and
its inputs before it reads or writes anything, so that ``phctl import-csv in.csv in.csv`` or
``phctl rollout m --data d.h5 --out d.h5`` is a usage error (exit 2) rather than a lost input.
Two paths are one file when they are the same path, one is a symbolic link to the other, or
they are hard links of one inode: compared by ``os.stat``'s (st_dev, st_ino) when both exist,
else by their resolved paths.

A label is a library parameter's name (``"out"``, ``"data"``), which the command line writes as
its flag (``--out``), or any other words (``"OUT.h5"``, ``"IN.csv"``), written as they are.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from pathlib import Path
from typing import TypeGuard

from ..errors import UsageError, WriteFailedError

PathLike = str | os.PathLike


def _is_path(value: object) -> TypeGuard[PathLike]:
    # Inputs may also be arrays or couplings given in memory; those are no file.
    return isinstance(value, os.PathLike) or (isinstance(value, str) and value != "")


def _params(*labels: str) -> tuple[str, ...]:
    """The labels that are library parameters (the command line writes their flags)."""
    return tuple(label for label in labels if label.isidentifier() and label == label.lower())


def same_file(a: PathLike, b: PathLike) -> bool:
    """Whether ``a`` and ``b`` are one file: the same inode where both exist, else the same resolved path."""
    try:
        sa, sb = os.stat(a), os.stat(b)
    except OSError:
        return Path(a).resolve() == Path(b).resolve()
    return (sa.st_dev, sa.st_ino) == (sb.st_dev, sb.st_ino)


def _which(a: PathLike, b: PathLike) -> str:
    return f"{a}" if os.fspath(a) == os.fspath(b) else f"{a} is the same file as {b}"


def refuse_overwriting_inputs(
    outputs: Mapping[str, PathLike | None], inputs: Mapping[str, object] | None = None
) -> None:
    """Refuse (UsageError, exit 2) an output that is one of ``inputs``, or another of ``outputs``.

    Arguments:
        outputs: label -> the path a command would write (None: not asked for).
        inputs: label -> a path the command reads (None, or a value that is not a path: skipped).

    The message names both labels before any path (a parameter's first mention becomes its flag).
    """
    outs = [(label, path) for label, path in outputs.items() if _is_path(path)]
    ins = [(label, path) for label, path in (inputs or {}).items() if _is_path(path)]
    for i, (label, path) in enumerate(outs):
        for source_label, source in ins:
            if same_file(path, source):
                raise UsageError(
                    f"{label} would overwrite the input {source_label} ({_which(path, source)}): "
                    "choose another output path; nothing was written",
                    param=_params(label, source_label),
                )
        for other_label, other in outs[:i]:
            if same_file(path, other):
                raise UsageError(
                    f"{label} and {other_label} are the same file ({_which(path, other)}): "
                    "give each output its own path; nothing was written",
                    param=_params(label, other_label),
                )


def refuse_paths_inside(paths: Mapping[str, PathLike | None], owner: str, directories: list[PathLike]) -> None:
    """Refuse (UsageError, exit 2) a path that lies in one of ``directories``, or is one of them:
    ``owner``'s own files (a store's objects and names), which a command reads or writes itself."""
    for label, path in paths.items():
        if not _is_path(path):
            continue
        here = Path(path).resolve()
        for directory in directories:
            top = Path(directory).resolve()
            if here == top or top in here.parents:
                raise UsageError(
                    f"{label} lies inside the objects and names of {owner} ({path}): "
                    "choose a path outside them; nothing was written",
                    param=_params(label),
                )


def output_directory(path: PathLike) -> Path:
    """The directory ``path`` would be written in; WriteFailedError (exit 8) if there is none."""
    path = Path(path)
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise WriteFailedError(f"cannot write {path}: directory {parent} does not exist; nothing was written")
    return parent

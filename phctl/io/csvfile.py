"""Long-format CSV measurements: one row per sample, trajectories told apart by an id column.

A file holds a time column, one column per state coordinate, optionally one per
control input and an id column. Rows of one trajectory must be in order of strictly
increasing time (they may interleave with other trajectories' rows); trajectories
keep the order of their first row. Sample k's controls act from its time to the
next sample's, so a trajectory's last controls are not used. Every problem is an
:class:`InvalidInputError` that names the file, and the line where there is one.
"""

from __future__ import annotations

import csv
import os
from pathlib import Path

import numpy as np

from ..data import Trajectories
from ..errors import InvalidInputError


def read_long_csv(  # noqa: C901 - a validator: one check, and one message, per way a CSV can be wrong
    path: str | os.PathLike,
    *,
    time: str,
    states: list[str],
    controls: list[str] | None = None,
    trajectory: str | None = None,
) -> Trajectories:
    """The trajectories of a long-format CSV, padded to the longest (see ``Trajectories.lengths``)."""
    path = Path(path)
    controls = list(controls or [])
    wanted = [time, *states, *controls, *([trajectory] if trajectory else [])]
    if not states:
        raise InvalidInputError("name at least one state column", param="states")
    repeated = sorted({c for c in wanted if wanted.count(c) > 1})
    if repeated:
        raise InvalidInputError(f"column {repeated[0]!r} is named twice", param="states")
    try:
        with open(path, newline="", encoding="utf-8-sig") as f:
            reader = csv.reader(f)
            header = next(reader, None)
            if header is None:
                raise InvalidInputError(f"{path}: the file is empty")
            header = [h.strip() for h in header]
            missing = [c for c in wanted if c not in header]
            if missing:
                raise InvalidInputError(
                    f"{path}: no column {missing[0]!r} (the header has: {', '.join(header) or 'nothing'})"
                )
            where = [header.index(c) for c in (time, *states, *controls)]
            id_at = header.index(trajectory) if trajectory else None
            rows: dict[str, list[tuple[int, list[float]]]] = {}
            for row in reader:
                line = reader.line_num
                if not any(cell.strip() for cell in row):
                    continue  # a blank line
                if len(row) != len(header):
                    raise InvalidInputError(f"{path} line {line}: {len(row)} cells, but the header has {len(header)}")
                values = [_number(path, line, header[i], row[i]) for i in where]
                rows.setdefault(row[id_at].strip() if id_at is not None else "", []).append((line, values))
    except FileNotFoundError:
        raise InvalidInputError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise InvalidInputError(f"{path}: is a directory, not a CSV file") from None
    except PermissionError:
        raise InvalidInputError(f"{path}: permission denied") from None
    except (UnicodeDecodeError, csv.Error) as e:
        raise InvalidInputError(f"{path}: not a readable CSV file ({e})") from None
    if not rows:
        raise InvalidInputError(f"{path}: the file holds a header but no samples")
    return _assemble(path, rows, len(states), len(controls), trajectory)


def _number(path, line: int, column: str, cell: str) -> float:
    try:
        value = float(cell)
    except ValueError:
        raise InvalidInputError(f"{path} line {line}: column {column!r} holds {cell.strip()!r}, not a number") from None
    if not np.isfinite(value):
        raise InvalidInputError(f"{path} line {line}: column {column!r} holds {cell.strip()!r}; values must be finite")
    return value


def _assemble(path, rows: dict, n: int, m: int, trajectory: str | None) -> Trajectories:
    longest = max(len(samples) for samples in rows.values())
    N = len(rows)
    time = np.zeros((N, longest))
    states = np.zeros((N, longest, n))
    controls = np.zeros((N, longest - 1, m))
    lengths = np.zeros(N, np.int64)
    for i, (name, samples) in enumerate(rows.items()):
        label = f"trajectory {name!r}" if trajectory else "the data"
        if len(samples) < 2:
            raise InvalidInputError(f"{path}: {label} has {len(samples)} sample; a trajectory needs at least 2")
        values = np.array([v for _, v in samples])
        t = values[:, 0]
        bad = np.flatnonzero(np.diff(t) <= 0)
        if bad.size:
            k = int(bad[0])
            what = "repeats" if t[k + 1] == t[k] else "goes back to"
            hint = "" if trajectory else " (several trajectories in one file need --trajectory ID)"
            raise InvalidInputError(
                f"{path} line {samples[k + 1][0]}: the time of {label} {what} {t[k + 1]:g} after {t[k]:g}; "
                f"times must increase{hint}"
            )
        L = len(samples)
        lengths[i] = L
        time[i, :L], time[i, L:] = t, t[-1]
        states[i, :L], states[i, L:] = values[:, 1 : 1 + n], values[-1, 1 : 1 + n]
        controls[i, : L - 1] = values[:-1, 1 + n :]
    mask = np.arange(longest - 1)[None, :] < (lengths - 1)[:, None]
    dt = float(np.mean(np.diff(time, axis=1)[mask]))
    return Trajectories(
        states=states,
        controls=controls if m else None,
        dt=dt,
        time=time,
        lengths=lengths if np.any(lengths < longest) else None,
    )

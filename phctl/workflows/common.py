"""What several workflows need: the store, checks of data against models, input warnings."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator, Sequence
from pathlib import Path

import numpy as np

from .._runtime.digest import content_hash
from .._runtime.precision import precision
from ..data import Trajectories
from ..errors import InvalidInputError, UsageError
from ..io.models import float64_objects, read_header
from ..io.paths import output_directory
from ..io.store import Store, check_name
from ..report import Reporter
from ..systems import SparseCoupling

ORDER_ONE = (0.1, 10.0)  # RMS values and time scales a tanh network takes as they are ("auto" leaves them raw)


def outside_order_one(values) -> bool:
    """Whether any of ``values`` (RMS values, a time scale) lies outside ORDER_ONE."""
    values = np.asarray(values)
    return bool(np.any((values < ORDER_ONE[0]) | (values > ORDER_ONE[1])))


def check_new_name(name: str | None) -> None:
    """Refuse a name for a new object before any work is done."""
    if name is not None:
        check_name(name)


def check_output_path(path: str | os.PathLike | None, suffixes: tuple[str, ...] = ()) -> None:
    """Refuse an output path that cannot be written, before any work is done."""
    if path is None:
        return
    path = Path(path)
    output_directory(path)  # a directory that does not exist: WriteFailedError (exit 8)
    if path.is_dir():
        raise InvalidInputError(f"cannot write {path}: it is a directory")
    if suffixes and path.suffix not in suffixes:
        raise InvalidInputError(f"{path}: expected a file ending in {' or '.join(suffixes)}")


def check_data_matches(model, data: Trajectories, path, *, hidden_ok: bool = False) -> None:
    """The data's state and control dimensions must be the model's (with ``hidden_ok``, its
    measured coordinates' where it has hidden ones; else such a model is refused)."""
    hidden = getattr(model, "hidden", 0)
    if hidden and not hidden_ok:
        raise InvalidInputError(
            f"the model has {hidden} hidden coordinate(s), which {path} cannot give a start for here: "
            "phctl rollout predicts with it (docs/hidden.md)"
        )
    measured = model.state_dim - hidden
    if data.state_dim != measured:
        raise InvalidInputError(
            f"{path}: states have dimension {data.state_dim} but the model's state dimension is {model.state_dim}"
            + (f" ({measured} measured, {hidden} hidden)" if hidden else "")
        )
    if data.controls is not None and data.control_dim != model.control_dim:
        raise InvalidInputError(
            f"{path}: controls have dimension {data.control_dim} but the model takes {model.control_dim} input(s)"
        )


@contextlib.contextmanager
def models_precision(x64: bool, store: Store, hashes, report: Reporter, *, announce: bool = True) -> Iterator[bool]:
    """:func:`phctl._runtime.precision.precision`, switched to float64 also when a model among ``hashes`` is.

    A one-line note says so, unless ``announce`` is off. Yields whether the body runs in float64.
    """
    wide = float64_objects(store, hashes)
    if wide and not x64 and announce:
        report.note(f"computing in float64: model {wide[0][:12]} is stored in float64 (made with --x64)")
    with precision(x64 or bool(wide)) as is_wide:
        yield is_wide


def input_warning(store: Store, submodel_hashes: Sequence[str | None], driven: list[bool] | None) -> str | None:
    """Name submodels that never saw a non-zero input but sit where an input is driven.

    ``submodel_hashes[i]`` is subsystem i's learned submodel, or None where it is not one (a
    known part); ``driven[i]`` says whether subsystem i's input is driven (None: unknown, no data).
    """
    learned = {h for h in submodel_hashes if h is not None}
    saw = {h: read_header(store, h).get("provenance", {}).get("saw_input", True) for h in learned}
    idle = [
        i + 1
        for i, h in enumerate(submodel_hashes)
        if h is not None and saw[h] is False and (driven is None or driven[i])
    ]
    if not idle:
        return None
    which = index_ranges(idle)
    if driven is None:
        return (
            f"submodel(s) {which} never saw a non-zero input in training (their learned G is zero): "
            "an input applied to those subsystems will have no effect"
        )
    return (
        f"the data drive the input of subsystem(s) {which}, whose submodel(s) never saw a non-zero input "
        "in training (learned G is zero): that input will have no effect on the prediction"
    )


def driven_subsystems(data: Trajectories, control_dims: tuple[int, ...]) -> list[bool]:
    """Per subsystem, whether the data drive any of its inputs."""
    channels = data.driven_inputs()
    if channels.size == 0:
        return [False] * len(control_dims)
    o = np.concatenate([[0], np.cumsum(control_dims)]).astype(int)
    return [bool(channels[o[i] : o[i + 1]].any()) for i in range(len(control_dims))]


def warn_idle_inputs(store: Store, hashes: Sequence[str | None], driven: list[bool] | None, report: Reporter) -> None:
    message = input_warning(store, hashes, driven)
    if message:
        report.warn(message)


def index_ranges(indices: list[int]) -> str:
    """[1, 2, 3, 7, 9, 10] -> '1-3, 7, 9-10'."""
    parts, start = [], None
    for i, v in enumerate(indices):
        if start is None:
            start = v
        if i + 1 == len(indices) or indices[i + 1] != v + 1:
            parts.append(str(start) if start == v else f"{start}-{v}")
            start = None
    return ", ".join(parts)


CouplingLike = str | os.PathLike | np.ndarray | SparseCoupling | None  # C, or the file that holds it


def resolve_system(spec, items: list[str] | None, coupling: CouplingLike, key: str) -> tuple[list[str], CouplingLike]:
    """Subsystems and C from a system file (``spec``) or as given, not both.

    ``key`` is what the file's entries give: "spec" (simulate) or "model" (compose).
    """
    from ..io.systemfile import read_system_file

    if spec is None:
        if not items:
            what = "subsystems" if key == "spec" else "refs"
            raise UsageError(f"give {what} (and coupling), or spec FILE.toml", param=(what, "coupling", "spec"))
        return list(items), coupling
    if items or coupling is not None:
        raise UsageError("give spec, or subsystems and coupling, not both", param=("spec", "coupling"))
    system = read_system_file(Path(spec), "spec" if key == "spec" else "model")
    return system.items, system.coupling


def load_parts(store: Store, description) -> tuple[list[str], list, list[bytes]]:
    """The submodels of a parts file: each part's model, or the kind itself where ``known``.

    Returns (hashes, models, objects): the objects of the known parts are to be written with
    the composite (under one lock, so that a refused command writes nothing). A model must
    have its part's dimensions.
    """

    from ..io.models import encode_known, load_models

    entries, wiring = description.entries, description.wiring
    refs = [e.model for e in entries if not e.known]
    missing = [e.name for e in entries if not e.known and e.model is None]
    if missing:
        raise InvalidInputError(f'part {missing[0]!r} needs model = "NAME" (a learned submodel) or known = true')
    loaded = dict(zip(refs, zip(*load_models(store, refs)))) if refs else {}
    hashes, models, objects = [], [], []
    for entry, part in zip(entries, wiring.parts):
        if entry.known:
            blob = encode_known(part)
            hashes.append(content_hash(blob))
            models.append(part)
            objects.append(blob)
            continue
        digest, model = loaded[entry.model]
        if (model.state_dim, model.control_dim) != (part.state_dim, part.control_dim):
            raise InvalidInputError(
                f"model {entry.model!r} of part {entry.name!r} has {model.state_dim} state dimension(s) and "
                f"{model.control_dim} input(s), but a {part.kind} has {part.state_dim} ({', '.join(part.coordinates)}) "
                f"and {part.control_dim}"
            )
        hashes.append(digest)
        models.append(model)
    return hashes, models, objects


def learned_hashes(hashes: list[str], description) -> list[str | None]:
    """A parts file's submodel hashes, None where the part is known (it has no training to warn about)."""
    return [None if e.known else h for h, e in zip(hashes, description.entries)]


def refuse_mask(data: Trajectories, path, command: str) -> None:
    """Refuse data with masked samples where ``command`` would fit or score the clipped values
    as data: only ``train`` and ``rollout`` leave masked samples out (docs/FORMATS.md)."""
    if data.mask is not None:
        raise InvalidInputError(
            f"{path}: holds a 'mask' of {int(data.mask.sum())} masked (clipped) sample(s), which {command} "
            "does not leave out; train and rollout do (write the file without 'mask' to use every sample)"
        )

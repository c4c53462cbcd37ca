"""Names wherever coordinates are chosen: a coordinate by its name or 0-based index, a
model by its store name; one resolver for every command that takes them."""

from __future__ import annotations

import dataclasses
import os
import re
from collections.abc import Mapping, Sequence

from ..errors import InvalidInputError
from ..io.store import Store
from ..models import ModelForm

# The ModelForm fields that choose state coordinates, and the words each takes besides them.
COORDINATE_FIELDS: Mapping[str, tuple[str, ...]] = {
    "dissipation_on": ("momenta", "all", "auto"),
    "input_on": ("all", "momenta"),
    "periodic": (),
    "input_map": ("identity",),
    "overflow": (),
}


def coordinate_index(token: str, names: Sequence[str] | None) -> int | None:
    """The 0-based index ``token`` gives: the position of a name in ``names``, else an integer
    written out (any, even out of range: the caller checks the range); None if it is neither."""
    token = token.strip()
    if names is not None and token in names:
        return list(names).index(token)
    return int(token) if re.fullmatch(r"-?[0-9]+", token) else None


def coordinate_indices(
    value: str, names: Sequence[str] | None, *, field: str, path: str | os.PathLike, words: Sequence[str] = ()
) -> str:
    """``value`` (a comma list of coordinates' names and 0-based indices, or one of ``words``)
    with each name written as its index; indices, words and empty items are left as they are
    for the config to check. A name that is not one of ``names`` (the data file's, None when it
    records none) is an InvalidInputError naming what there is."""
    text = str(value).strip()
    if text in words:
        return value
    out, renamed = [], False
    for token in text.split(","):
        token = token.strip()
        index = coordinate_index(token, names) if token else None
        if token and index is None:
            if names is None:
                raise InvalidInputError(
                    f"{field} {token!r} is not a 0-based index, and {path} records no coordinate names "
                    "(attribute 'coordinates', which import-csv --states writes); give indices like 0,2",
                    param=field,
                )
            raise InvalidInputError(
                f"{field} {token!r} names no coordinate of {path}; its coordinates are {', '.join(names)} "
                f"(or 0-based indices 0..{len(names) - 1})",
                param=field,
            )
        renamed |= names is not None and token in names
        out.append(str(index) if names is not None and token in names else token)
    return ",".join(out) if renamed else value


def name_coordinates(form: ModelForm, names: Sequence[str] | None, path: str | os.PathLike) -> ModelForm:
    """``form`` with the coordinates its ``COORDINATE_FIELDS`` name written as indices."""
    chosen = {k: getattr(form, k) for k in COORDINATE_FIELDS}
    return dataclasses.replace(
        form,
        **{
            k: coordinate_indices(v, names, field=k, path=path, words=COORDINATE_FIELDS[k])
            for k, v in chosen.items()
            if isinstance(v, str)
        },
    )


def model_label(st: Store, digest: str, ref: str | None = None) -> str:
    """What a figure calls a model: ``ref`` where it is a name of ``digest``, else the first of
    its names, else its hash's first 12 digits."""
    refs = st.refs()
    if ref is not None and refs.get(ref) == digest:
        return ref
    names = sorted(n for n, d in refs.items() if d == digest)
    return names[0] if names else digest[:12]

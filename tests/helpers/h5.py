"""HDF5 files read back in tests. h5py types ``group[name]`` as any node (a group, a dataset, a
named datatype) and a dataset's contents as any selection: these say which one a test expects."""

from __future__ import annotations

import h5py
import numpy as np


def dataset(group: h5py.Group, name: str) -> h5py.Dataset:
    """``group[name]``, which must be a dataset."""
    node = group[name]
    assert isinstance(node, h5py.Dataset), f"{name} is a {type(node).__name__}, not a dataset"
    return node


def array(group: h5py.Group, name: str) -> np.ndarray:
    """All of dataset ``name`` (``group[name][()]``), which must be an array, not a scalar or empty."""
    value = dataset(group, name)[()]
    assert isinstance(value, np.ndarray), f"{name} holds a {type(value).__name__}, not an array"
    return value


def number(node: h5py.Group | h5py.Dataset, name: str) -> float:
    """Attribute ``name``, which must be a real number (h5py types attributes as arrays)."""
    value = node.attrs[name]
    assert isinstance(value, (int, float, np.integer, np.floating)), f"attribute {name} is {value!r}"
    return float(value)


def text(node: h5py.Group | h5py.Dataset, name: str) -> str:
    """Attribute ``name``, which must be a string."""
    value = node.attrs[name]
    assert isinstance(value, str), f"attribute {name} is {value!r}"
    return value

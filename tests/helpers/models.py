"""Small models, and comparing models leaf by leaf."""

from __future__ import annotations

import equinox as eqx
import jax
import numpy as np

from phctl.io.models import load_model
from phctl.io.store import Store
from phctl.models import PHNN, PHNNConfig
from phctl.systems import Composite


def make_model(seed: int = 0) -> PHNN:
    """An untrained PHNN of two states and one input."""
    return PHNN(PHNNConfig(2, 1), key=jax.random.PRNGKey(seed))


def array_leaves(model: object) -> list[np.ndarray]:
    """A model's array leaves (its parameters and constants), as NumPy arrays."""
    return [np.asarray(a) for a in jax.tree_util.tree_leaves(eqx.filter(model, eqx.is_array))]


def identical(a: object, b: object) -> bool:
    """Whether two models hold the same bits in every array leaf."""
    return all(np.array_equal(x, y) for x, y in zip(array_leaves(a), array_leaves(b)))


def load_phnn(store: Store, digest: str) -> PHNN:
    """``load_model`` for an object that must hold a PHNN (load_model returns any model)."""
    model = load_model(store, digest)
    assert isinstance(model, PHNN), f"{digest[:12]} holds a {type(model).__name__}, not a PHNN"
    return model


def load_composite(store: Store, digest: str) -> Composite:
    """``load_model`` for an object that must hold a composite."""
    model = load_model(store, digest)
    assert isinstance(model, Composite), f"{digest[:12]} holds a {type(model).__name__}, not a composite"
    return model

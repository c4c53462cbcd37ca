"""Small models, and comparing models leaf by leaf."""

from __future__ import annotations

import equinox as eqx
import jax
import numpy as np

from phctl.phnn import PHNN, PHNNConfig


def make_model(seed: int = 0) -> PHNN:
    """An untrained PHNN of two states and one input."""
    return PHNN(PHNNConfig(2, 1), key=jax.random.PRNGKey(seed))


def array_leaves(model: object) -> list[np.ndarray]:
    """A model's array leaves (its parameters and constants), as NumPy arrays."""
    return [np.asarray(a) for a in jax.tree_util.tree_leaves(eqx.filter(model, eqx.is_array))]


def identical(a: object, b: object) -> bool:
    """Whether two models hold the same bits in every array leaf."""
    return all(np.array_equal(x, y) for x, y in zip(array_leaves(a), array_leaves(b)))

"""Host-side values onto the device by a transfer, with no program of their own."""

from __future__ import annotations

import jax
import numpy as np


def to_device(values, dtype=None):
    """``values`` (an array or number, or a tuple or other pytree of them) on the device, cast on
    the host to ``dtype`` first where one is given (IEEE rounding, the bits XLA's convert gives).

    A transfer: ``jnp.asarray`` would compile a program per shape and dtype (a cast on the
    device another), seconds per command in a cold start. Host-side constants (a step, weights,
    a cast model's arrays) and data go to the device through this one function.
    """
    if dtype is not None:
        values = jax.tree_util.tree_map(lambda a: np.asarray(a, dtype), values)
    return jax.device_put(values)

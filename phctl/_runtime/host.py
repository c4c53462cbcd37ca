"""Host-side values onto the device by a transfer, with no program of their own."""

from __future__ import annotations

import jax
import numpy as np


def to_device(values, dtype=None):
    """``values`` (a tuple or other pytree of arrays) on the device; with ``dtype``, ``values`` is
    one array (or number, or sequence of numbers), cast on the host first (IEEE rounding, the bits
    XLA's convert gives).

    A transfer: ``jnp.asarray`` would compile a program per shape and dtype (a cast on the
    device another), seconds per command in a cold start. Host-side constants (a step, weights,
    a cast model's arrays) and data go to the device through this one function.
    """
    return jax.device_put(values if dtype is None else np.asarray(values, dtype))

"""Functions of a linkage's positions: each coordinate's first harmonics (an angle's cos and
sin) or, for a coordinate that is not an angle, its first two powers, and products of them
over at most ``PAIR_PRODUCTS`` coordinates.

Two users, one definition: the linkage start's least squares fits M(q) and V(q) on these
functions (``phctl.training._linkage_start``), and a model with ``potential_harmonics`` carries
V's part on them as weights of its own (``PHNN.potential_weight``, ``PHNN._harmonics``), so the
fitted V goes into the model exactly instead of through a network's fit of it.
"""

from __future__ import annotations

import itertools

import numpy as np

PAIR_PRODUCTS = 2  # products of at most this many coordinates' functions


def harmonic_orders(d: int, constant_only: bool = False) -> np.ndarray:
    """[k, d]: each function's order per coordinate (0: 1; 1: cos or z; 2: sin or z^2), the
    constant function first (alone with ``constant_only``)."""
    orders = [(0,) * d]
    if not constant_only:
        for count in range(1, PAIR_PRODUCTS + 1):
            for which in itertools.combinations(range(d), count):
                for harmonics in itertools.product((1, 2), repeat=count):
                    alpha = [0] * d
                    for i, a in zip(which, harmonics):
                        alpha[i] = a
                    orders.append(tuple(alpha))
    return np.asarray(orders)


def harmonic_values(q, orders: np.ndarray, angles, center=None, scale=None, xp=np):
    """(phi [S, k], d phi / dq [S, k, d]) at q [S, d]: an angle's functions of q itself, another
    coordinate's of z = (q - center) / scale (default 0 and 1), in NumPy (or ``xp``: jax.numpy)."""
    f, df = [], []
    for i, angle in enumerate(angles):
        if angle:
            c, s = xp.cos(q[:, i]), xp.sin(q[:, i])
            f.append(xp.stack([xp.ones_like(c), c, s], 1))
            df.append(xp.stack([xp.zeros_like(c), -s, c], 1))
        else:
            shift = 0.0 if center is None else center[i]
            step = 1.0 if scale is None else scale[i]
            z = (q[:, i] - shift) / step
            f.append(xp.stack([xp.ones_like(z), z, z * z], 1))
            df.append(xp.stack([xp.zeros_like(z), xp.ones_like(z), 2 * z], 1) / step)
    f, df = xp.stack(f, 1), xp.stack(df, 1)  # [S, d, 3]
    d = len(angles)
    each = xp.stack([f[:, i, orders[:, i]] for i in range(d)], 1)  # [S, d, k]
    deach = xp.stack([df[:, i, orders[:, i]] for i in range(d)], 1)
    phi = xp.prod(each, axis=1)
    grad = xp.stack([deach[:, j] * xp.prod(xp.delete(each, j, axis=1), axis=1) for j in range(d)], -1)
    return phi, grad

"""A learned state-dependent composition term C_phi(x) (paper section 5.2)."""

from __future__ import annotations

import equinox as eqx
import jax.numpy as jnp
import numpy as np


class StateCoupling(eqx.Module):
    """A state-dependent composition term C_phi(x_c) (paper 5.2, general case).

    An MLP of the composite state gives the entries above the diagonal in the
    allowed off-diagonal blocks; the entries below are their negatives. So C_phi(x)
    is skew-symmetric with zero diagonal blocks for every x, by construction.
    """

    net: eqx.nn.MLP
    upper_rows: tuple[int, ...] = eqx.field(static=True)
    upper_cols: tuple[int, ...] = eqx.field(static=True)
    width: int = eqx.field(static=True)
    depth: int = eqx.field(static=True)

    def __init__(self, state_dim: int, entries, *, width: int = 32, depth: int = 2, key):
        self.upper_rows = tuple(int(a) for a, _ in entries)
        self.upper_cols = tuple(int(b) for _, b in entries)
        self.width, self.depth = width, depth
        self.net = eqx.nn.MLP(state_dim, max(1, len(entries)), width, depth, activation=jnp.tanh, key=key)

    def values(self, x):
        return self.net(x)[: len(self.upper_rows)]

    def apply(self, x, h):
        c = self.values(x)
        a, b = np.asarray(self.upper_rows, int), np.asarray(self.upper_cols, int)
        return jnp.zeros_like(h).at[a].add(c * h[b]).at[b].add(-c * h[a])

    def dense(self, x):
        c = self.values(x)
        a, b = np.asarray(self.upper_rows, int), np.asarray(self.upper_cols, int)
        return jnp.zeros((x.shape[0], x.shape[0]), x.dtype).at[a, b].set(c).at[b, a].set(-c)

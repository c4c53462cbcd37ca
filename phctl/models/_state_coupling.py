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

    With ``units`` = (center, scale, time_energy) the network sees the standardised state
    z = (x - center) / scale and gives the standardised entries c(z), so that
    C_phi(x)_ab = c_ab(z) s_a s_b / time_energy: the same term in any units, as a PHNN with
    units is (``time_energy`` the composite's time x energy scale,
    :func:`phctl.coupling.state_coupling_units`). Without, the network sees x as it is.
    """

    net: eqx.nn.MLP
    upper_rows: tuple[int, ...] = eqx.field(static=True)
    upper_cols: tuple[int, ...] = eqx.field(static=True)
    width: int = eqx.field(static=True)
    depth: int = eqx.field(static=True)
    units: tuple[tuple[float, ...], tuple[float, ...], float] | None = eqx.field(static=True, default=None)

    def __init__(self, state_dim: int, entries, *, width: int = 32, depth: int = 2, key, units=None):
        self.upper_rows = tuple(int(a) for a, _ in entries)
        self.upper_cols = tuple(int(b) for _, b in entries)
        self.width, self.depth = width, depth
        self.net = eqx.nn.MLP(state_dim, max(1, len(entries)), width, depth, activation=jnp.tanh, key=key)
        if units is not None:
            center, scale, time_energy = units
            units = (tuple(map(float, center)), tuple(map(float, scale)), float(time_energy))
            if len(units[0]) != state_dim or len(units[1]) != state_dim:
                raise ValueError(f"state coupling units: one center and one scale per coordinate ({state_dim})")
        self.units = units

    @property
    def scale(self) -> tuple[float, ...] | None:
        """Each coordinate's scale (None: the term has no units)."""
        return None if self.units is None else self.units[1]

    def values(self, x):
        k = len(self.upper_rows)
        if self.units is None:
            return self.net(x)[:k]
        center, scale, time_energy = self.units
        s = np.asarray(scale, np.float64)
        gain = s[list(self.upper_rows)] * s[list(self.upper_cols)] / time_energy
        z = (x - np.asarray(center, x.dtype)) / np.asarray(scale, x.dtype)
        return self.net(z)[:k] * gain.astype(x.dtype)

    def apply(self, x, h):
        c = self.values(x)
        a, b = np.asarray(self.upper_rows, int), np.asarray(self.upper_cols, int)
        return jnp.zeros_like(h).at[a].add(c * h[b]).at[b].add(-c * h[a])

    def dense(self, x):
        c = self.values(x)
        a, b = np.asarray(self.upper_rows, int), np.asarray(self.upper_cols, int)
        return jnp.zeros((x.shape[0], x.shape[0]), x.dtype).at[a, b].set(c).at[b, a].set(-c)

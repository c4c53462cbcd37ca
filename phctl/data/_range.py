"""The magnitudes of data a model can learn and predict in the compute dtype, checked at load.

A model computes with the states in their own units as well as standardised ones: the
networks see z = (x - center) / scale, but the energy H = energy_scale h(z) (~ x^2), the errors
in the data's units and the metrics' sums of squares are formed from x itself. In float32,
data of about 1e-20 then underflow and data of about 1e20 overflow, though each value on its
own is a float32 and the networks see them standardised; training diverges only after the
program is compiled. So data are refused as they are read, in one line, when a state
coordinate's root mean square lies outside :data:`RANGES`: the squares of float32's bounds are
1e-30 and 1e30, eight orders of magnitude inside its normal range (1.2e-38 to 3.4e38), room for
the sums over many samples that losses and metrics take.

Measured (300 steps of ``phctl train`` on 16 simulated spring-mass-damper trajectories of 100
steps, their states multiplied by a factor, then ``phctl rollout``): factors 1e-15 and 1e15
train in float32 as well as 1e-5 and 1e5 (one-step share 0.12, rollout share 0.049); at 1e16
and 1e17 the share degrades (0.14, 0.16), at 1e18 the metrics overflow (share 0.002), at 1e-18
the errors underflow to 0, and at 1e-30, 1e-20, 1e20, 1e25 and 1e30 training diverges. In
float64, factors 1e-30, 1e30, 1e-150 and 1e150 train as 1 does (share 0.089); at 1e-160 and
1e160 the units' products of scales overflow. The time step and the inputs are standardised
without squares of their own: either multiplied by 1e-30 or 1e30 trains as at 1.
"""

from __future__ import annotations

import os

import numpy as np

from ..errors import InvalidInputError
from ._trajectories import Trajectories

RANGES = {"float32": (1e-15, 1e15), "float64": (1e-150, 1e150)}
"""The root mean squares of a state coordinate that train and predict, per compute dtype."""


def check_range(data: Trajectories, path: str | os.PathLike, x64: bool = False) -> None:
    """Refuse ``data`` (read from ``path``) whose magnitudes the compute dtype cannot carry.

    Each state coordinate's root mean square over the valid samples must lie within ``RANGES``
    of float32 (float64 under ``x64``); a coordinate that is zero throughout is left alone.
    Raises InvalidInputError (exit 3) naming the first coordinate outside, the range that works
    and, in float32, float64 (``x64``) as the remedy.
    """
    dtype = "float64" if x64 else "float32"
    lo, hi = RANGES[dtype]
    names = data.meta.get("coordinates")
    names = list(names) if names is not None and len(names) == data.state_dim else None
    wide_lo, wide_hi = RANGES["float64"]
    remedy = "" if x64 else f", or compute in float64 (x64: about {wide_lo:g} to {wide_hi:g})"
    for i, m in enumerate(_rms(data.valid_states())):
        if m == 0 or lo <= m <= hi:
            continue
        label = f"state coordinate {i}" + (f" ({names[i]})" if names else "")
        raise InvalidInputError(
            f"{path}: {label} has magnitude (RMS) {m:.3g}; {dtype} learns and predicts states of about "
            f"{lo:g} to {hi:g} (their squares, such as an energy, must stay within {dtype}'s range): "
            f"rescale the data{remedy}",
            param=() if x64 else "x64",
        )


def _rms(values: np.ndarray) -> np.ndarray:
    """Each column's root mean square, in float64, without overflowing for values near its range."""
    a = np.asarray(values, np.float64).reshape(-1, np.shape(values)[-1])
    if a.shape[0] == 0:
        return np.zeros(a.shape[1])
    with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
        top = np.max(np.abs(a), axis=0)
        safe = np.where(top > 0, top, 1.0)
        return np.where(np.isfinite(top), top * np.sqrt(np.mean(np.square(a / safe), axis=0)), np.inf)

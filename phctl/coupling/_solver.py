"""Gauss-Newton iterations for the coupling fits, with the host-side convergence test."""

from __future__ import annotations

import numpy as np


def _converged(delta: np.ndarray, c: np.ndarray) -> bool:
    """A Gauss-Newton step below 10 ulp of the largest unknown (or of 1): nothing left to gain."""
    eps = float(np.finfo(c.dtype).eps)
    return float(np.max(np.abs(delta))) <= 10 * eps * max(1.0, float(np.max(np.abs(c))))


def gauss_newton(step, unknowns: tuple, iterations: int) -> tuple:
    """Gauss-Newton from ``unknowns`` (a tuple of arrays; the first one is C's free values):
    ``step(*unknowns)``, one compiled program, gives their updates, until the update of the
    first is below 10 ulp (``_converged``). The sums and the test run on the host, in the
    unknowns' dtype: IEEE additions, the bits XLA's would give, without a program of their own."""
    unknowns = tuple(np.asarray(v) for v in unknowns)
    for _ in range(iterations):
        deltas = tuple(np.asarray(d) for d in step(*unknowns))
        unknowns = tuple(v + d for v, d in zip(unknowns, deltas))
        if _converged(deltas[0], unknowns[0]):
            break
    return unknowns

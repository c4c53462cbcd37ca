"""Gauss-Newton iterations for the coupling fits, with the host-side convergence test.

Why not optimistix's ``GaussNewton`` or ``LevenbergMarquardt`` (the same job: a few unknowns,
a few iterations, a residual nearly linear in them): optimistix traces the whole iteration
into one program (a ``while_loop`` around the residual, its Jacobian and lineax's solve), which
is what made the cold start's largest program when phctl's linear start used it (see
``phctl.training._linear``, which dropped it on 2026-12-21; it is no longer a dependency).
Here only the step is compiled (``_gauss_newton_step``, ``_window_step``, called once per
iteration), and the sums and the stopping test run on the host in the unknowns' dtype. Its
results would also differ in the last bits (lineax's QR against ``jnp.linalg.lstsq``'s SVD, its
own stopping rule), and the fitted C must keep the same bytes in the store and outputs.
"""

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

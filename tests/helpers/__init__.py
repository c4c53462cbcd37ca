"""What several test modules (and the scripts under tests/scripts/) share.

Test modules import from here, never from each other or from conftest.py, which holds the
fixtures only. This module imports no JAX (helpers.models and helpers.training do), so that a
script may import it without loading JAX.
"""

from __future__ import annotations

import importlib.util
import subprocess
import sys
from pathlib import Path
from types import ModuleType
from typing import Any

import equinox as eqx
import numpy as np
import numpy.typing as npt

TESTS = Path(__file__).resolve().parents[1]
ROOT = TESTS.parent

# The subsystems of the small_data fixture's datasets and trained models.
S1 = "spring-mass-damper:m=1,k=1.2,b=1.7"
S2 = "spring-mass-damper:m=1,k=1.5,b=1.7"


def rounding(dtype: npt.DTypeLike, scale: float = 1.0, terms: int = 1) -> float:
    """How far rounding moves a quantity that is zero in exact arithmetic (a power violation, a
    skew residual, a difference of two programs' results): the gamma_n bound of a sum of ``terms``
    products whose absolute values add up to ``scale``, 2 * terms * eps(dtype) * scale. Compare
    such quantities absolutely against this: a tolerance relative to the quantity itself fails
    whenever rounding lands on the other side of zero."""
    return 2.0 * terms * float(np.finfo(dtype).eps) * float(scale)


@eqx.filter_jit
def _power_terms(model: Any, x: Any, u: Any) -> tuple[Any, Any, Any]:
    """(grad H(x), the vector field, the output) in one program (eagerly, each is many)."""
    return model.grad_hamiltonian(x), model.vector_field(x, u), model.output(x)


@eqx.filter_jit
def _power_violation(model: Any, x: Any, u: Any) -> Any:
    return model.power_violation(x, u)


def power_violation(model: Any, x: Any, u: Any) -> float:
    """model.power_violation(x, u), h . f - y . u, computed in one program (compare it against
    :func:`power_rounding`)."""
    return float(_power_violation(model, x, u))


def power_rounding(model: Any, x: Any, u: Any) -> float:
    """rounding() for model.power_violation(x, u) = h . f - y . u, in x's dtype, at the size of
    the products it sums (h = grad H(x), f the vector field, y the output)."""
    h, f, y = _power_terms(model, x, u)
    magnitude = np.sum(np.abs(np.asarray(h) * np.asarray(f))) + np.sum(np.abs(np.asarray(y) * np.asarray(u)))
    return rounding(np.asarray(x).dtype, float(magnitude), terms=len(h) + len(u))


def cli_power_rounding(metrics: dict[str, Any], terms: int, dtype: npt.DTypeLike = np.float32) -> float:
    """rounding() for a ``phctl rollout --json`` max power violation, which has no model at hand:
    ``terms`` (n + m) products of the size of the squared state norm (h and f are about as large
    as x for the O(1) parameters the tests use)."""
    return rounding(dtype, max(1.0, metrics["mean_state_norm"]) ** 2, terms=terms)


def spread_units(n: int) -> Any:
    """Units of n coordinates far from order one (centres 3..40, scales 0.5..12, one input of
    scale 20), so that an identity checked under them is not one of the standardised units."""
    from phctl.models import Units

    return Units(
        center=tuple(np.linspace(3.0, 40.0, n)),
        scale=tuple(np.linspace(0.5, 12.0, n)),
        control_scale=(20.0,),
        time_scale=39.0,
        energy_scale=0.03,
    )


def run_cli(*args: object, cwd: str | Path | None = None) -> tuple[int, str, str]:
    """phctl as a user runs it: a real process. Returns (exit code, stdout, stderr)."""
    p = subprocess.run([sys.executable, "-m", "phctl", *map(str, args)], capture_output=True, text=True, cwd=cwd)
    return p.returncode, p.stdout, p.stderr


def load_module(path: Path) -> ModuleType:
    """A Python file outside the tests (an example, a benchmark) imported by its path, with its
    own directory on sys.path while it loads, as when it runs as a script (a benchmark imports
    its siblings)."""
    spec = importlib.util.spec_from_file_location(path.stem, path)
    assert spec is not None, path
    assert spec.loader is not None, path
    module = importlib.util.module_from_spec(spec)
    sys.path.insert(0, str(path.parent))
    try:
        spec.loader.exec_module(module)
    finally:
        sys.path.remove(str(path.parent))
    return module

"""phctl chain-coupling: write the paper's chain composition matrix for k subsystems."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from .console import ConsoleReporter


def chain_coupling(
    k: Annotated[int, typer.Argument(help="Number of (dq, p) subsystems in the chain.")],
    out: Annotated[Path, typer.Argument(help="Output: .npy (dense) or .npz (sparse, scipy's coo layout).")],
) -> None:
    """Write the chain C: spring i+1 joins mass i to mass i+1 (C(p_i, dq_i+1) = 1 = -C(dq_i+1, p_i))."""
    from .. import workflows

    workflows.write_chain_coupling(k, out, report=ConsoleReporter())

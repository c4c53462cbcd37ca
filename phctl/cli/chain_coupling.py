"""phctl chain-coupling: write the paper's chain composition matrix for k subsystems."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from .common import check_output_path, note


def chain_coupling(
    k: Annotated[int, typer.Argument(help="Number of (dq, p) subsystems in the chain.")],
    out: Annotated[Path, typer.Argument(help="Output: .npy (dense) or .npz (sparse, scipy's coo layout).")],
) -> None:
    """Write the chain C: spring i+1 joins mass i to mass i+1 (C(p_i, dq_i+1) = 1 = -C(dq_i+1, p_i))."""
    from ..errors import InvalidInputError

    if k < 1:
        raise InvalidInputError(f"a chain needs k >= 1 subsystems, got {k}")
    check_output_path(out, (".npy", ".npz"))
    from ..systems import chain_coupling as make
    from .common import save_coupling

    save_coupling(out, make(k, sparse=out.suffix == ".npz"))
    note(f"wrote {out}: {2 * k}x{2 * k} chain coupling of {k} subsystems")

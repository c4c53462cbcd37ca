"""phctl chain-coupling: write the paper's chain composition matrix for k subsystems."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from .common import check_output_path, note


def chain_coupling(
    k: Annotated[int, typer.Argument(help="Number of (dq, p) subsystems in the chain.")],
    out: Annotated[Path, typer.Argument(help="Output .npy file.")],
) -> None:
    """Write the chain C: spring i+1 joins mass i to mass i+1 (C(p_i, dq_i+1) = 1 = -C(dq_i+1, p_i))."""
    from ..errors import InvalidInputError

    if k < 1:
        raise InvalidInputError(f"a chain needs k >= 1 subsystems, got {k}")
    check_output_path(out, (".npy",))
    import numpy as np

    from ..io.atomic import atomic_path
    from ..systems import chain_coupling as make

    with atomic_path(out) as tmp:
        with open(tmp, "wb") as f:
            np.save(f, make(k))
    note(f"wrote {out}: {2 * k}x{2 * k} chain coupling of {k} subsystems")

"""How a training runs, apart from what it computes. Without JAX at import, so that the
command line refuses bad combinations before it loads JAX."""

from __future__ import annotations

import dataclasses

from ..errors import UsageError


@dataclasses.dataclass(frozen=True)
class Execution:
    """How a training runs, apart from what it computes.

    Attributes:
        seeds: None for one model (of the options' seed), or an ensemble trained in one
            program, one model per seed, each equal to its single-seed run bit for bit.
        vectorize: with several seeds, one vmapped computation (members then differ
            from their single-seed runs by float32 rounding).
        devices: None (one), a count, "all", or "auto" (one per ensemble member, up to
            the device or core count).
        distributed: join a multi-process run first (process 0 writes the store).
        eval_every: also evaluate the test data every N steps (0: only at the end).
        checkpoint_every: save a checkpoint in the store every N steps (0: never).
        resume: continue from this run's checkpoint, if there is one.
    """

    seeds: tuple[int, ...] | None = None
    vectorize: bool = False
    devices: int | str | None = None
    distributed: bool = False
    eval_every: int = 0
    checkpoint_every: int = 0
    resume: bool = False

    def __post_init__(self):
        if self.vectorize and self.seeds is None:
            raise UsageError("vectorize needs seeds", param=("vectorize", "seeds"))
        if self.seeds is not None and not self.seeds:
            raise UsageError("seeds must name at least one seed", param="seeds")
        for field in ("checkpoint_every", "eval_every"):
            if getattr(self, field) < 0:
                raise UsageError(f"{field} must be >= 0, got {getattr(self, field)}", param=field)

    @property
    def ensemble(self) -> bool:
        return self.seeds is not None

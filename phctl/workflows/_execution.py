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
        restarts: train this many seeds (the options' seed and the ones after it) in one
            program, as ``seeds`` would, and store only the one whose model has the lowest
            validation error (needs held-out validation data); 1: one model, as before.
    """

    seeds: tuple[int, ...] | None = None
    vectorize: bool = False
    devices: int | str | None = None
    distributed: bool = False
    eval_every: int = 0
    checkpoint_every: int = 0
    resume: bool = False
    restarts: int = 1

    def __post_init__(self):
        if self.vectorize and self.seeds is None:
            raise UsageError("vectorize needs seeds", param=("vectorize", "seeds"))
        if self.seeds is not None and not self.seeds:
            raise UsageError("seeds must name at least one seed", param="seeds")
        if self.restarts < 1:
            raise UsageError(f"restarts must be >= 1, got {self.restarts}", param="restarts")
        if self.restarts > 1 and self.seeds is not None:
            raise UsageError(
                "restarts keep one of several seeds, seeds keep them all; give one or the other",
                param=("restarts", "seeds"),
            )
        for field in ("checkpoint_every", "eval_every"):
            if getattr(self, field) < 0:
                raise UsageError(f"{field} must be >= 0, got {getattr(self, field)}", param=field)

    @property
    def ensemble(self) -> bool:
        return self.seeds is not None

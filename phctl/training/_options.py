"""Training options, the optimiser they describe, and what training returns.

Without JAX at import (optax loads when an optimiser is built), so that the command line
reads the options' defaults cheaply."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Any, Generic, Literal, TypeVar, get_args

from ..errors import UsageError

if TYPE_CHECKING:
    from ..models import PHNN
    from ..systems.base import AbstractPortHamiltonian

Schedule = Literal["cosine", "constant"]
Keep = Literal["last", "best"]
M = TypeVar("M", bound="AbstractPortHamiltonian")  # the trained model's type: a PHNN, or a composite with ``trainable``


# The options added after the first stored format, which a model's provenance records only where
# they are not at their defaults (the default being what every model of before was trained with).
LATER_OPTIONS = ("horizon", "keep", "patience", "refine", "bootstrap")


@dataclasses.dataclass(frozen=True)
class TrainOptions:
    steps: int = 20_000
    batch_size: int = 32
    learning_rate: float = 1e-3
    seed: int = 0
    schedule: Schedule = "cosine"  # decays from learning_rate to 0; "constant" is the paper's
    horizon: tuple[int, int] = (1, 1)  # window length K from the first to the second (a curriculum); an int K: (K, K)
    keep: Keep = "last"  # with validation: "best" keeps the model of the lowest validation error
    patience: int = 0  # with validation: stop after this many validations without improvement (0: never)
    refine: int = 0  # with validation: at most this many full-batch L-BFGS iterations after Adam (see refine)
    bootstrap: bool = False  # draw minibatches from a resample of the data, one per seed (bagging)

    def __post_init__(self):
        if isinstance(self.horizon, int):  # type: ignore[unreachable]  # horizon=8: windows of 8 steps throughout
            object.__setattr__(self, "horizon", (self.horizon, self.horizon))
        first, last = self.horizon
        if not (1 <= first <= last):
            raise UsageError(
                f"horizon must be K >= 1 or FIRST:LAST with 1 <= FIRST <= LAST, got {first}:{last}", param="horizon"
            )
        if self.keep not in get_args(Keep):
            raise UsageError(f"keep must be 'best' or 'last', got {self.keep!r}", param="keep")
        if self.refine < 0:
            raise UsageError(f"refine must be >= 0, got {self.refine}", param="refine")
        if self.patience < 0:
            raise UsageError(f"patience must be >= 0, got {self.patience}", param="patience")
        if self.steps < 1:
            raise UsageError(f"steps must be >= 1, got {self.steps}", param="steps")
        if self.batch_size < 1:
            raise UsageError(f"batch_size must be >= 1, got {self.batch_size}", param="batch_size")
        if not (self.learning_rate > 0 and math.isfinite(self.learning_rate)):
            raise UsageError(
                f"learning_rate must be a finite number > 0, got {self.learning_rate}", param="learning_rate"
            )
        if self.schedule not in get_args(Schedule):
            raise UsageError(f"schedule must be 'constant' or 'cosine', got {self.schedule!r}", param="schedule")

    def optimiser(self):
        return make_optimiser(*self.optimiser_spec)

    def check_validation(self, validating: bool) -> None:
        """Refuse keep best, patience and refine without validation: they choose by it."""
        for given, what in ((self.keep == "best", "keep best"), (self.patience, "patience"), (self.refine, "refine")):
            if given and not validating:
                raise UsageError(
                    f"{what} needs val_fraction: it chooses by validation", param=(what.split()[0], "val_fraction")
                )

    @property
    def optimiser_spec(self) -> tuple:
        """What the optimiser is built from (a static, hashable key of compiled programs)."""
        return (self.learning_rate, self.schedule, self.steps)

    def to_json(self) -> dict:
        fields = dataclasses.asdict(self)
        fields["horizon"] = list(self.horizon)
        defaults = {f.name: f.default for f in dataclasses.fields(self)}
        for name in LATER_OPTIONS:  # at their defaults, left out: a model trained as before keeps its hash
            if getattr(self, name) == defaults[name]:
                del fields[name]
        return fields

    @property
    def multi_step(self) -> bool:
        return self.horizon != (1, 1)


@dataclasses.dataclass
class FitResult(Generic[M]):
    model: M
    history: list[dict]  # every LOG_EVERY steps (and eval point): step, train_loss, test_error / val_error if evaluated
    selection: dict | None = None  # with validation: which model was kept (see :func:`train`)
    refinement: dict | None = None  # after :func:`refine`: its record
    start: dict | None = None  # a quadratic model's check against its linear start (phctl.workflows.train)


@dataclasses.dataclass(frozen=True)
class Selection:
    """Keep-best's record of one member under validation: the step and error of its best model so
    far, how many validations since it improved, the last validation error, and the step at which
    patience stopped the run (None: it ran to the end). A checkpoint stores it as
    :meth:`to_json`'s dict, the stored model's provenance with the ``keep`` rule beside it."""

    best_step: int
    best_error: float
    since: int = 0
    final_error: float | None = None
    stopped_at: int | None = None

    @classmethod
    def start(cls, error: float) -> Selection:
        """The start as the first candidate (a non-finite error: one that any error improves on)."""
        return cls(0, error if math.isfinite(error) else float("inf"))

    def validated(self, error: float, step: int) -> Selection:
        """After a validation error at ``step``: the new best if it improves, else one more since."""
        if error < self.best_error:
            return dataclasses.replace(self, best_step=step, best_error=error, since=0, final_error=error)
        return dataclasses.replace(self, since=self.since + 1, final_error=error)

    def to_json(self) -> dict:
        return {
            "best_step": self.best_step,
            "best_error": self.best_error,
            "since": self.since,
            "final_error": self.final_error,
            "stopped_at": self.stopped_at,
        }

    @classmethod
    def from_json(cls, record: dict) -> Selection:
        return cls(**{f.name: record[f.name] for f in dataclasses.fields(cls) if f.name in record})


@dataclasses.dataclass
class TrainState:
    """Where training stands after ``step`` steps: enough to continue bit-identically."""

    params: PHNN  # the trainable leaves (eqx.partition of the model)
    opt_state: object
    step: int
    history: list  # list[dict]; an ensemble's: one such list per member
    pending_losses: list  # per-step losses (floats) since the last history entry; an ensemble's: one list per member
    best: object = None  # with validation: the params of the best validation error so far (same tree as params)
    selection: list[Selection] | None = None  # with validation: per member, its keep-best record


LOG_EVERY = 1000


def make_optimiser(learning_rate: float, schedule: str, steps: int):
    import optax

    lr = optax.cosine_decay_schedule(learning_rate, steps) if schedule == "cosine" else learning_rate
    return optax.adam(lr)


@dataclasses.dataclass(frozen=True)
class Monitor:
    """What training watches between its compiled blocks; none of it changes what is computed.

    Attributes:
        evaluate: model -> a held-out error, run every ``eval_every`` steps when that is > 0,
            and always at the end; recorded as ``test_error``.
        eval_every: see ``evaluate``; also how often ``validate`` runs (0: every LOG_EVERY steps).
        validate: model -> an error on held-out trajectories, run as often and at the end:
            ``TrainOptions.keep == "best"`` keeps the model of its lowest value and
            ``patience`` stops after that many validations without improvement.
        on_block: receives a progress dict after each compiled block.
        block_size: the most steps in one compiled block.
    """

    evaluate: Callable[[Any], float] | None = None
    eval_every: int = 0
    validate: Callable[[Any], float] | None = None
    on_block: Callable[[dict], None] | None = None
    block_size: int = LOG_EVERY


@dataclasses.dataclass(frozen=True)
class Checkpoints:
    """Saving and resuming a training run.

    Attributes:
        every: pass the state to ``save`` every this many steps (0: never).
        save: receives a :class:`TrainState`.
        resume: such a state: training continues to exactly the model an uninterrupted run
            gives (the minibatch of step s depends on s alone).
    """

    every: int = 0
    save: Callable[[TrainState], None] | None = None
    resume: TrainState | None = None

"""The work of each command, as functions of paths, refs and options that return results.

The command line, ``phctl demo``, the examples and the tests call these; a command
module only declares options, calls one of them and prints. They never print: notes,
warnings and progress go to a :class:`phctl.report.Reporter` (by default, warnings only,
as :class:`PhctlWarning`).

The names below load on first use, so that ``phctl.workflows.store`` (the store verbs,
which need no JAX) answers without importing JAX.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING

_EXPORTS = {
    "bound": "bounding",
    "BoundResult": "bounding",
    "compose": "composing",
    "ComposeResult": "composing",
    "fit_coupling": "coupling",
    "FitResult": "coupling",
    "StateDependent": "coupling",
    "demo": "demonstration",
    "DemoResult": "demonstration",
    "import_csv": "importing",
    "ImportResult": "importing",
    "rollout": "rollouts",
    "RolloutResult": "rollouts",
    "simulate": "simulation",
    "Excitation": "simulation",
    "SimulateResult": "simulation",
    "write_chain_coupling": "simulation",
    "train": "training",
    "Architecture": "training",
    "Execution": "training",
    "TrainedModel": "training",
    "TrainResult": "training",
}

if TYPE_CHECKING:
    from ..report import PhctlWarning as PhctlWarning
    from ..report import Reporter as Reporter
    from ..training import TrainOptions as TrainOptions
    from . import store as store
    from .bounding import BoundResult as BoundResult
    from .bounding import bound as bound
    from .composing import ComposeResult as ComposeResult
    from .composing import compose as compose
    from .coupling import FitResult as FitResult
    from .coupling import StateDependent as StateDependent
    from .coupling import fit_coupling as fit_coupling
    from .demonstration import DemoResult as DemoResult
    from .demonstration import demo as demo
    from .importing import ImportResult as ImportResult
    from .importing import import_csv as import_csv
    from .rollouts import RolloutResult as RolloutResult
    from .rollouts import rollout as rollout
    from .simulation import Excitation as Excitation
    from .simulation import SimulateResult as SimulateResult
    from .simulation import simulate as simulate
    from .simulation import write_chain_coupling as write_chain_coupling
    from .training import Architecture as Architecture
    from .training import Execution as Execution
    from .training import TrainedModel as TrainedModel
    from .training import TrainResult as TrainResult
    from .training import train as train
else:
    from ..report import PhctlWarning as PhctlWarning
    from ..report import Reporter as Reporter


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(f".{_EXPORTS[name]}", __name__), name)
    if name == "TrainOptions":
        from ..training import TrainOptions

        return TrainOptions
    if name == "store":
        return importlib.import_module(".store", __name__)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


__all__ = [  # grouped by module
    "bound",
    "BoundResult",
    "compose",
    "ComposeResult",
    "fit_coupling",
    "FitResult",
    "StateDependent",
    "demo",
    "DemoResult",
    "import_csv",
    "ImportResult",
    "rollout",
    "RolloutResult",
    "simulate",
    "Excitation",
    "SimulateResult",
    "write_chain_coupling",
    "train",
    "Architecture",
    "Execution",
    "TrainedModel",
    "TrainResult",
    "PhctlWarning",
    "Reporter",
    "TrainOptions",
    "store",
]

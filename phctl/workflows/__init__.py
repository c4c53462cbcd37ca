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
    "bound": "bound",
    "BoundResult": "bound",
    "compose": "compose",
    "ComposeResult": "compose",
    "fit_coupling": "coupling",
    "FitResult": "coupling",
    "StateDependent": "coupling",
    "demo": "demo",
    "DemoResult": "demo",
    "rollout": "rollout",
    "RolloutResult": "rollout",
    "simulate": "simulate",
    "Excitation": "simulate",
    "SimulateResult": "simulate",
    "write_chain_coupling": "simulate",
    "train": "train",
    "Architecture": "train",
    "Execution": "train",
    "TrainedModel": "train",
    "TrainResult": "train",
}

if TYPE_CHECKING:
    from ..report import PhctlWarning as PhctlWarning
    from ..report import Reporter as Reporter
    from ..training import TrainOptions as TrainOptions
    from . import store as store
    from .bound import BoundResult as BoundResult
    from .bound import bound as bound
    from .compose import ComposeResult as ComposeResult
    from .compose import compose as compose
    from .coupling import FitResult as FitResult
    from .coupling import StateDependent as StateDependent
    from .coupling import fit_coupling as fit_coupling
    from .demo import DemoResult as DemoResult
    from .demo import demo as demo
    from .rollout import RolloutResult as RolloutResult
    from .rollout import rollout as rollout
    from .simulate import Excitation as Excitation
    from .simulate import SimulateResult as SimulateResult
    from .simulate import simulate as simulate
    from .simulate import write_chain_coupling as write_chain_coupling
    from .train import Architecture as Architecture
    from .train import Execution as Execution
    from .train import TrainedModel as TrainedModel
    from .train import TrainResult as TrainResult
    from .train import train as train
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

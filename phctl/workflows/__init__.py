"""The work of each command, as functions of paths, refs and options that return results.

The command line, ``phctl demo``, the examples and the tests call these; a command
module only declares options, calls one of them and prints. They never print: notes,
warnings and progress go to a :class:`Reporter` (by default, warnings only, as
:class:`PhctlWarning`).
"""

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

# The workflows' public names, listed once (``__init__.py`` loads each on first use).

from . import store as store
from ._execution import Execution as Execution
from .bounding import BoundResult as BoundResult
from .bounding import bound as bound
from .composing import ComposeResult as ComposeResult
from .composing import compose as compose
from .coupling import FitCouplingResult as FitCouplingResult
from .coupling import StateDependent as StateDependent
from .coupling import fit_coupling as fit_coupling
from .demonstration import DemoResult as DemoResult
from .demonstration import demo as demo
from .ensembles import CalibrateResult as CalibrateResult
from .ensembles import EstimateResult as EstimateResult
from .ensembles import calibrate as calibrate
from .ensembles import estimate as estimate
from .importing import ImportResult as ImportResult
from .importing import import_csv as import_csv
from .rollouts import RolloutResult as RolloutResult
from .rollouts import rollout as rollout
from .simulation import Excitation as Excitation
from .simulation import SimulateResult as SimulateResult
from .simulation import simulate as simulate
from .simulation import write_chain_coupling as write_chain_coupling
from .training import TrainedModel as TrainedModel
from .training import TrainResult as TrainResult
from .training import train as train

# phctl.training's public names, listed once (``__init__.py`` loads each on first use).

from ._linear import LINEAR_HORIZON as LINEAR_HORIZON
from ._linear import LINEAR_RESIDUALS as LINEAR_RESIDUALS
from ._linear import linear_start as linear_start
from ._loop import fit as fit
from ._loop import fit_ensemble as fit_ensemble
from ._loop import init_model as init_model
from ._loop import initial_ensemble_state as initial_ensemble_state
from ._loop import initial_state as initial_state
from ._losses import multi_step_loss as multi_step_loss
from ._losses import one_step_loss as one_step_loss
from ._options import Checkpoints as Checkpoints
from ._options import FitResult as FitResult
from ._options import Keep as Keep
from ._options import Monitor as Monitor
from ._options import Schedule as Schedule
from ._options import Selection as Selection
from ._options import TrainOptions as TrainOptions
from ._options import TrainState as TrainState
from ._options import make_optimiser as make_optimiser
from ._refine import refine as refine
from ._windows import Curriculum as Curriculum
from ._windows import Windows as Windows
from ._windows import horizon_stages as horizon_stages
from ._windows import make_windows as make_windows
from ._windows import window_error as window_error

"""Training a PHNN on the paper's one-step loss, or on windows of K steps.

Steps run as compiled blocks (``lax.scan``) with the data resident on the device;
evaluation and progress happen only between blocks. :func:`fit_ensemble` runs one block
for many seeds in one program, and a device mesh shares out a model's minibatches or an
ensemble's members. Every random choice comes from ``seed``: the minibatch of step s is
drawn with ``fold_in(key, s)``, so the result does not depend on the block size, and the
same data, options and seed give a bit-identical model. Held-out ``validate`` errors can
keep the best model and stop early (``TrainOptions.keep``, ``patience``); :func:`refine`
continues with full-batch L-BFGS.
"""

from ._loop import fit as fit
from ._loop import fit_ensemble as fit_ensemble
from ._loop import init_model as init_model
from ._loop import initial_ensemble_state as initial_ensemble_state
from ._loop import initial_state as initial_state
from ._loop import seed_array as seed_array
from ._losses import multi_step_loss as multi_step_loss
from ._losses import one_step_loss as one_step_loss
from ._options import LOG_EVERY as LOG_EVERY
from ._options import FitResult as FitResult
from ._options import TrainOptions as TrainOptions
from ._options import TrainState as TrainState
from ._options import make_optimiser as make_optimiser
from ._refine import refine as refine
from ._windows import Curriculum as Curriculum
from ._windows import Windows as Windows
from ._windows import horizon_stages as horizon_stages
from ._windows import make_windows as make_windows
from ._windows import window_error as window_error

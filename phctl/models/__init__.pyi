# The learned models' public names, listed once (``__init__.py`` loads each on first use).

from ._config import ActivationKind as ActivationKind
from ._config import DissipationKind as DissipationKind
from ._config import HamiltonianKind as HamiltonianKind
from ._config import InputKind as InputKind
from ._config import PHNNConfig as PHNNConfig
from ._config import StructureKind as StructureKind
from ._config import Units as Units
from ._config import UnitsMode as UnitsMode
from ._identifiability import TOLERANCE as TOLERANCE
from ._identifiability import Identifiability as Identifiability
from ._identifiability import check_linearisation as check_linearisation
from ._identifiability import check_model as check_model
from ._identifiability import free_directions as free_directions
from ._identifiability import linear_samples as linear_samples
from ._identifiability import linearisation as linearisation
from ._identifiability import linearisation_points as linearisation_points
from ._identifiability import mean_linearisation as mean_linearisation
from ._identifiability import patterns as patterns
from ._identifiability import standardised_linearisation as standardised_linearisation
from ._identifiability import symmetric_basis as symmetric_basis
from ._phnn import PHNN as PHNN
from ._phnn import canonical_structure as canonical_structure
from ._phnn import check_structure as check_structure
from ._phnn import trainable_filter as trainable_filter
from ._state_coupling import StateCoupling as StateCoupling

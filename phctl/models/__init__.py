"""Learned models: the port-Hamiltonian neural network (PHNN), its units and identifiability
check, and the learned state-dependent composition term."""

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
from ._identifiability import symmetric_basis as symmetric_basis
from ._phnn import PHNN as PHNN
from ._phnn import DissipationKind as DissipationKind
from ._phnn import HamiltonianKind as HamiltonianKind
from ._phnn import InputKind as InputKind
from ._phnn import PHNNConfig as PHNNConfig
from ._phnn import StructureKind as StructureKind
from ._phnn import Units as Units
from ._phnn import canonical_structure as canonical_structure
from ._phnn import check_structure as check_structure
from ._phnn import trainable_filter as trainable_filter
from ._state_coupling import StateCoupling as StateCoupling

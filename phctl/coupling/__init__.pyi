# phctl.coupling's public names, listed once (``__init__.py`` loads each on first use).

from ._fit import chain_mask as chain_mask
from ._fit import check_method as check_method
from ._fit import coupling_scale as coupling_scale
from ._fit import estimate_coupling as estimate_coupling
from ._fit import fit_coupling_lstsq as fit_coupling_lstsq
from ._fit import fit_gains as fit_gains
from ._fit import fit_state_coupling as fit_state_coupling
from ._fit import free_entries as free_entries
from ._fit import min_transitions as min_transitions
from ._fit import refine_coupling_rk4 as refine_coupling_rk4
from ._fit import state_coupling_units as state_coupling_units

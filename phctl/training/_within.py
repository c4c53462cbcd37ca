"""One part learned inside an assembly: the composite of frozen parts, the part, and the known C.

An :class:`Assembly` is a composite whose only trainable leaves are one PHNN's (the part's):
the training loop (:func:`phctl.training.fit` with :func:`assembly_filter`) fits the composite's
vector field to the whole assembly's data, so the part's H, R and G are learned through the
known interconnection C and the frozen parts' energies. Its errors are weighed per coordinate by
the assembly data's scales (``error_scale``), as a PHNN with units weighs its own.
"""

from __future__ import annotations

from typing import cast

import equinox as eqx
import jax
import numpy as np
from jaxtyping import Array, Float

from ..models import PHNN, trainable_filter
from ..systems.base import AbstractPortHamiltonian
from ..systems.composite import Composite


class Assembly(AbstractPortHamiltonian):
    """``composite`` with ``composite.models[index]`` the part being learned (a PHNN); every
    other leaf frozen. ``error_scale`` [n_c] divides the prediction errors of the losses."""

    composite: Composite
    error_scale: Float[Array, " nc"]
    index: int = eqx.field(static=True)

    @property
    def state_dim(self) -> int:
        return self.composite.state_dim

    @property
    def control_dim(self) -> int:
        return self.composite.control_dim

    @property
    def part(self) -> PHNN:
        """The part being learned (a PHNN; during a linear start, its networks as constants)."""
        return cast(PHNN, self.composite.models[self.index])

    def with_part(self, part) -> Assembly:
        return eqx.tree_at(lambda a: a.composite.models[a.index], self, part)

    def hamiltonian(self, x):
        return self.composite.hamiltonian(x)

    def grad_hamiltonian(self, x):
        return self.composite.grad_hamiltonian(x)

    def structure(self, x):
        return self.composite.structure(x)

    def dissipation(self, x):
        return self.composite.dissipation(x)

    def input_matrix(self, x):
        return self.composite.input_matrix(x)

    def vector_field_from_grad(self, x, h, u):
        return self.composite.vector_field_from_grad(x, h, u)


def assemble_with(parts: list, position: int, part: PHNN, coupling, error_scale) -> Assembly:
    """The assembly of ``parts`` (frozen models and known parts) with ``part`` at ``position``
    (whatever ``parts[position]`` holds is replaced), joined by ``coupling`` (checked by the
    caller, as :func:`phctl.systems.assemble` checks it)."""
    subsystems = list(parts)
    subsystems[position] = part
    composite = Composite(subsystems, coupling)
    index = composite.assignment[position]
    if sum(a == index for a in composite.assignment) != 1:
        raise ValueError("the learned part must be one subsystem of the assembly, not shared")
    scale = jax.device_put(np.asarray(error_scale, composite.coupling_vals.dtype))
    return Assembly(composite, scale, index)


def assembly_filter(assembly: Assembly):
    """The trainable leaves of ``assembly``: the part's (:func:`phctl.models.trainable_filter`), nothing else."""
    spec = jax.tree_util.tree_map(lambda _: False, assembly)
    return eqx.tree_at(lambda a: a.composite.models[a.index], spec, replace=trainable_filter(assembly.part))

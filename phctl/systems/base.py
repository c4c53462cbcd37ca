"""The port-Hamiltonian form shared by true systems, learned models and composites.

    dx/dt = (J(x) - R(x)) grad H(x) + G(x) u,      y = G(x)^T grad H(x)

A concrete system supplies ``hamiltonian``, ``structure`` (J), ``dissipation`` (R)
and ``input_matrix`` (G) for one state ``x`` of shape (n,) (callers ``jax.vmap``
over batches); everything else follows from them.
"""

from __future__ import annotations

import abc
from typing import TYPE_CHECKING

import equinox as eqx
import jax
import jax.numpy as jnp
from jaxtyping import Array, Float


class AbstractPortHamiltonian(eqx.Module):
    """A port-Hamiltonian system in explicit state-input-output form.

    Concrete classes also provide ``state_dim`` (n) and ``control_dim`` (m), as
    static fields or properties.
    """

    if TYPE_CHECKING:
        # Declared for the type checker only. At run time neither an abstract property
        # (a subclass's static field would not override it) nor ``eqx.AbstractVar`` (which
        # type checkers take for a dataclass field, required by every subclass's
        # ``__init__``) fits subclasses that define these as fields and as properties.

        @property
        def state_dim(self) -> int: ...

        @property
        def control_dim(self) -> int: ...

    @abc.abstractmethod
    def hamiltonian(self, x: Float[Array, " n"]) -> Float[Array, ""]:
        """The stored energy H(x)."""

    @abc.abstractmethod
    def structure(self, x: Float[Array, " n"]) -> Float[Array, "n n"]:
        """The skew-symmetric interconnection J(x)."""

    @abc.abstractmethod
    def dissipation(self, x: Float[Array, " n"]) -> Float[Array, "n n"]:
        """The symmetric positive semi-definite dissipation R(x)."""

    @abc.abstractmethod
    def input_matrix(self, x: Float[Array, " n"]) -> Float[Array, "n m"]:
        """The input matrix G(x)."""

    @property
    def transforms_coupling(self) -> bool:
        """Whether the system's state x is not the (q, p) in which it composes: then a composite
        couples it through T(x), the Jacobian of (q, p) -> x, as T C T^T grad H (a linkage
        learned in measured velocities, docs/linkages.md). False: T = I."""
        return False

    def efforts_to_canonical(self, x: Float[Array, " n"], h: Float[Array, " n"]) -> Float[Array, " n"]:
        """T(x)^T h: grad_x H as the efforts of the coordinates it composes in (h itself here)."""
        return h

    def flows_from_canonical(self, x: Float[Array, " n"], f: Float[Array, " n"]) -> Float[Array, " n"]:
        """T(x) f: a flow in the coordinates it composes in as one in x (f itself here)."""
        return f

    def grad_hamiltonian(self, x: Float[Array, " n"]) -> Float[Array, " n"]:
        return jax.grad(self.hamiltonian)(x)

    def vector_field_from_grad(
        self, x: Float[Array, " n"], h: Float[Array, " n"], u: Float[Array, " m"]
    ) -> Float[Array, " n"]:
        """(J - R) h + G u for a given h = grad H(x); composites reuse h."""
        return (self.structure(x) - self.dissipation(x)) @ h + self.input_matrix(x) @ u

    def vector_field(self, x: Float[Array, " n"], u: Float[Array, " m"]) -> Float[Array, " n"]:
        return self.vector_field_from_grad(x, self.grad_hamiltonian(x), u)

    def output(self, x: Float[Array, " n"]) -> Float[Array, " m"]:
        """The power-conjugate output y = G(x)^T grad H(x)."""
        return self.output_from_grad(x, self.grad_hamiltonian(x))

    def output_from_grad(self, x: Float[Array, " n"], h: Float[Array, " n"]) -> Float[Array, " m"]:
        """y = G(x)^T h for a given h = grad H(x)."""
        return self.input_matrix(x).T @ h

    def power_violation(self, x: Float[Array, " n"], u: Float[Array, " m"]) -> Float[Array, ""]:
        """dH/dt - y^T u at (x, u), computed pointwise as grad H . f - y . u.

        Passivity of the port-Hamiltonian form makes this equal to
        h^T J h - h^T R h <= 0 up to rounding, whatever H is.
        """
        return self.vector_field_and_power_violation(x, u)[1]

    def vector_field_and_power_violation(
        self, x: Float[Array, " n"], u: Float[Array, " m"]
    ) -> tuple[Float[Array, " n"], Float[Array, ""]]:
        """(f(x, u), dH/dt - y^T u) from one grad H(x): a rollout scores passivity at each
        step for the price of two dot products (``phctl.integrate.rollout``'s ``observe``)."""
        h = self.grad_hamiltonian(x)
        f = self.vector_field_from_grad(x, h, u)
        return f, jnp.dot(h, f) - jnp.dot(self.output_from_grad(x, h), u)

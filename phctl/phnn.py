"""The port-Hamiltonian neural network (paper section 4).

H_theta is an MLP and grad H comes from autodiff; R_theta = L L^T with L
lower-triangular with non-negative diagonal (an MLP of x, a constant, or absent);
G_theta is a constant (initialised to zero, so a model trained on unforced data
keeps G = 0), an MLP of x, or absent; J is known.
"""

from __future__ import annotations

import dataclasses
from typing import Literal

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, PRNGKeyArray

from .errors import InvalidInputError
from .systems.base import AbstractPortHamiltonian

DissipationKind = Literal["mlp", "constant", "none"]
InputKind = Literal["constant", "mlp", "none"]
StructureKind = Literal["canonical", "interleaved", "custom"]
_ACTIVATIONS = {"tanh": jnp.tanh, "softplus": jax.nn.softplus, "relu": jax.nn.relu, "gelu": jax.nn.gelu}


@dataclasses.dataclass(frozen=True)
class PHNNConfig:
    """Everything needed, with the leaves, to rebuild a PHNN (stored as JSON)."""

    state_dim: int
    control_dim: int
    width: int = 32
    depth: int = 2
    activation: str = "tanh"
    dissipation: DissipationKind = "mlp"
    input: InputKind = "constant"
    structure: StructureKind = "canonical"

    def __post_init__(self):
        if self.state_dim < 1:
            raise InvalidInputError("a PHNN needs a state dimension of at least 1")
        if self.control_dim < 0:
            raise InvalidInputError("control dimension must be >= 0")
        if self.width < 1 or self.depth < 0:
            raise InvalidInputError("hidden width must be >= 1 and depth >= 0")
        if self.activation not in _ACTIVATIONS:
            raise InvalidInputError(f"unknown activation {self.activation!r}; choose from {', '.join(_ACTIVATIONS)}")
        for field, allowed in (
            ("dissipation", ("mlp", "constant", "none")),
            ("input", ("constant", "mlp", "none")),
            ("structure", ("canonical", "interleaved", "custom")),
        ):
            if getattr(self, field) not in allowed:
                raise InvalidInputError(f"--{field} must be one of {', '.join(allowed)}, got {getattr(self, field)!r}")
        if self.structure in ("canonical", "interleaved") and self.state_dim % 2:
            raise InvalidInputError(
                f"a {self.structure} J needs an even state dimension (q, p pairs), got {self.state_dim}; "
                "give J from a file with --structure-file"
            )

    def to_json(self) -> dict:
        return dataclasses.asdict(self)


def canonical_structure(n: int, *, interleaved: bool = False) -> np.ndarray:
    """[[0, I], [-I, 0]] for states (q..., p...); for (q1, p1, q2, p2, ...) if interleaved."""
    d = n // 2
    J = np.zeros((n, n))
    for i in range(d):
        q, p = (2 * i, 2 * i + 1) if interleaved else (i, d + i)
        J[q, p], J[p, q] = 1.0, -1.0
    return J


def check_structure(J: np.ndarray, n: int) -> None:
    if J.shape != (n, n):
        raise InvalidInputError(f"structure matrix J has shape {J.shape}; the data's state dimension needs ({n}, {n})")
    if not np.all(np.isfinite(J)):
        raise InvalidInputError("structure matrix J contains NaN or inf")
    if np.max(np.abs(J + J.T), initial=0.0) > 1e-6 * max(1.0, float(np.max(np.abs(J), initial=0.0))):
        raise InvalidInputError("structure matrix J is not skew-symmetric (need J = -J^T)")


def _lower_triangular(entries: Float[Array, " k"], n: int) -> Float[Array, "n n"]:
    rows, cols = np.tril_indices(n)
    L = jnp.zeros((n, n), entries.dtype).at[rows, cols].set(entries)
    # Non-negative diagonal: |.| reaches exactly zero (true R often has zero rows),
    # which a softplus could only approach.
    return L.at[np.diag_indices(n)].set(jnp.abs(jnp.diagonal(L)))


class PHNN(AbstractPortHamiltonian):
    hamiltonian_net: eqx.nn.MLP
    dissipation_net: eqx.nn.MLP | None
    dissipation_param: Float[Array, " k"] | None
    input_net: eqx.nn.MLP | None
    input_param: Float[Array, "n m"] | None
    J: Float[Array, "n n"]
    config: PHNNConfig = eqx.field(static=True)
    state_dim: int = eqx.field(static=True)
    control_dim: int = eqx.field(static=True)

    def __init__(self, config: PHNNConfig, *, J=None, key: PRNGKeyArray):
        n, m = config.state_dim, config.control_dim
        self.config, self.state_dim, self.control_dim = config, n, m
        act = _ACTIVATIONS[config.activation]
        kh, kr, kg = jax.random.split(key, 3)
        mlp = lambda out, k: eqx.nn.MLP(n, out, config.width, config.depth, activation=act, key=k)  # noqa: E731
        self.hamiltonian_net = mlp("scalar", kh)
        ntri = n * (n + 1) // 2
        self.dissipation_net = mlp(ntri, kr) if config.dissipation == "mlp" else None
        # A constant L starts small and random: at L = 0 the gradient of L L^T vanishes.
        self.dissipation_param = 0.1 * jax.random.normal(kr, (ntri,)) if config.dissipation == "constant" else None
        self.input_net = mlp(n * m, kg) if config.input == "mlp" and m > 0 else None
        self.input_param = jnp.zeros((n, m)) if config.input == "constant" else None
        if config.structure == "custom":
            if J is None:
                raise InvalidInputError("structure 'custom' needs J (pass --structure-file J.npy)")
            J = np.asarray(J, dtype=float)
            check_structure(J, n)
        else:
            J = canonical_structure(n, interleaved=config.structure == "interleaved")
        self.J = jnp.asarray(J, dtype=jnp.zeros(()).dtype)

    def hamiltonian(self, x):
        return self.hamiltonian_net(x)

    def structure(self, x):
        return jax.lax.stop_gradient(self.J)

    def cholesky_factor(self, x) -> Float[Array, "n n"]:
        n = self.state_dim
        if self.dissipation_net is not None:
            return _lower_triangular(self.dissipation_net(x), n)
        if self.dissipation_param is not None:
            return _lower_triangular(self.dissipation_param, n)
        return jnp.zeros((n, n), x.dtype)

    def dissipation(self, x):
        L = self.cholesky_factor(x)
        return L @ L.T

    def input_matrix(self, x):
        n, m = self.state_dim, self.control_dim
        if self.input_net is not None:
            return self.input_net(x).reshape(n, m)
        if self.input_param is not None:
            return self.input_param
        return jnp.zeros((n, m), x.dtype)


def trainable_filter(model: PHNN):
    """Which leaves the optimiser updates: every array but the known J."""
    spec = jax.tree_util.tree_map(eqx.is_inexact_array, model)
    return eqx.tree_at(lambda m: m.J, spec, replace=False)

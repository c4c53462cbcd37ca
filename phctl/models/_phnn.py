"""The port-Hamiltonian neural network (paper section 4).

H_theta is an MLP and grad H comes from autodiff, or, when separable, the sum
V(q) + T(p) of two MLPs; R_theta = L L^T with L lower-triangular with non-negative
diagonal (an MLP of x, a constant, or absent), and L's non-zero entries only in the
rows and columns of the coordinates dissipation acts on (``dissipation_on``), or only
on its diagonal; G_theta is a constant (initialised to zero, so a model trained on
unforced data keeps G = 0), an MLP of x, or absent, with rows outside ``input_on``
zero; J is known, or, with ``structure="general"``, J(x) = S(x) - S(x)^T with S strictly
upper triangular from an MLP of x (skew by construction, for parts without (q, p) pairs:
docs/general.md).

Restricting R is what makes the learned energy identifiable: with R free on every
coordinate, many (H, R) give the same vector field (docs/identifiability.md).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
from jaxtyping import Array, Float, PRNGKeyArray

from ..errors import InvalidInputError
from ..systems.base import AbstractPortHamiltonian
from ._config import UNITS_IN_MODEL, ActivationKind, PHNNConfig, Units
from ._harmonics import harmonic_orders, harmonic_values

_ACTIVATIONS: dict[ActivationKind, Callable[[jax.Array], jax.Array]] = {
    "tanh": jnp.tanh,
    "softplus": jax.nn.softplus,
    "relu": jax.nn.relu,
    "gelu": jax.nn.gelu,
}


def _features(x, coordinates: tuple[int, ...], angles: tuple[int, ...]):
    """x at ``coordinates``, each angle among them as (cos, sin): the networks' input."""
    parts = []
    for i in coordinates:
        parts += [jnp.cos(x[i : i + 1]), jnp.sin(x[i : i + 1])] if i in angles else [x[i : i + 1]]
    return jnp.concatenate(parts)


# Coulomb friction (PHNNConfig.friction): r_i = mu_i / sqrt(z_i^2 + FRICTION_DELTA^2) on velocity
# i's momentum in the standardised units (z = v / s_v, not centred: the friction turns at v = 0),
# mu = softplus(a) learned. The width is a choice, not learned: 5% of the velocity's spread (of
# 0.05 in the data's own units for data of order one, which train does not standardise); learned
# with mu, Levenberg-Marquardt on the arm of benchmarks/linkage_friction.py drove it to its lower
# bound or to a viscous R (delta >> |v|) instead (benchmarks/README.md).
FRICTION_DELTA = 0.05
FRICTION_MU_START = 0.05  # softplus' slope 0.05 there: the linear start and Adam can move it


def _softplus_inverse(y: float) -> float:
    return float(np.log(np.expm1(y)))


# The overflow's gate before the linear start: at 2 standard deviations above the coordinate's
# mean, 0.1 of one wide (standardised). The start tries it at these quantiles of the
# coordinate's range, fits each, and keeps the best (phctl.training's start_overflow).
OVERFLOW_LEVEL, OVERFLOW_WIDTH = 2.0, 0.1
OVERFLOW_QUANTILES = (0.8, 0.9, 0.95, 0.99)
MASS_EPS = 1e-3  # M = K (L L^T + eps I) K: positive definite whatever L is (standardised units)


def _spd_inverse(M: Float[Array, "d d"]) -> Float[Array, "d d"]:
    """M^-1 of a symmetric positive definite M, exactly symmetric: in closed form for one or two
    pairs (a linkage of two joints compiles no factorisation), else through its inverse made symmetric."""
    d = M.shape[0]
    if d == 1:
        return 1.0 / M
    if d == 2:
        a, b, c = M[0, 0], M[0, 1], M[1, 1]
        return jnp.stack([jnp.stack([c, -b]), jnp.stack([-b, a])]) / (a * c - b * b)
    inverse = jnp.linalg.inv(M)
    return 0.5 * (inverse + inverse.T)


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


def _lower_triangular(entries: Float[Array, " k"], n: int, rows: np.ndarray, cols: np.ndarray) -> Float[Array, "n n"]:
    """L with ``entries`` at (rows, cols) and zeros elsewhere, so R = L L^T is zero outside them.

    One gather from a static index of the entries (a zero appended for the rest), not a scatter
    into zeros: the same values, and under jvp, vmap and grad fewer operations to trace and to
    compile (fit-coupling's Gauss-Newton step differentiates it forward inside RK4's stages)."""
    where = np.full((n, n), len(rows), np.int32)
    where[rows, cols] = np.arange(len(rows))
    # Non-negative diagonal: |.| reaches exactly zero (true R often has zero rows),
    # which a softplus could only approach.
    entries = jnp.where(rows == cols, jnp.abs(entries), entries)
    return jnp.append(entries, jnp.zeros((), entries.dtype))[where]


class UnitArrays(eqx.Module):
    """A PHNN's :class:`Units` as arrays: leaves of the model, not constants of its static
    config, so that the programs compiled for one recording's units serve every recording of
    the same shapes. Never trained (:func:`trainable_filter`) and not in the stored payload
    (the object's header keeps them, in its config)."""

    center: Float[Array, " n"]
    scale: Float[Array, " n"]
    control_scale: Float[Array, " m"]
    time_scale: Float[Array, ""]
    energy_scale: Float[Array, ""]

    @classmethod
    def of(cls, units: Units, dtype=None) -> UnitArrays:
        """``units`` as arrays of ``dtype`` (default: JAX's default float), placed without a program."""
        dtype = jax.dtypes.canonicalize_dtype(np.float64) if dtype is None else dtype
        values = (units.center, units.scale, units.control_scale, units.time_scale, units.energy_scale)
        with np.errstate(over="ignore"):  # beyond float32 (an energy of 1e40): inf, as a constant would be
            return cls(*(jax.device_put(np.asarray(v, dtype)) for v in values))

    def values(self) -> Units:
        """The units as Python floats (on the host: not inside a compiled program)."""
        return Units(
            tuple(np.asarray(self.center).tolist()),
            tuple(np.asarray(self.scale).tolist()),
            tuple(np.asarray(self.control_scale).tolist()),
            float(self.time_scale),
            float(self.energy_scale),
        )


def split_units(config: PHNNConfig) -> tuple[PHNNConfig, UnitArrays | None]:
    """(``config`` with its units as the marker UNITS_IN_MODEL, those units as arrays) for a
    config whose units are values; (``config``, None) for any other."""
    if not isinstance(config.units, Units):
        return config, None
    return dataclasses.replace(config, units=UNITS_IN_MODEL), UnitArrays.of(config.units)


def units_of(model) -> Units | None:
    """The units of a PHNN's training data (:class:`Units`), or None: a PHNN without units, or
    a model that is not a PHNN (a known part, a composite). On the host only."""
    return model.units.values() if isinstance(model, PHNN) and model.units is not None else None


class PHNN(AbstractPortHamiltonian):
    hamiltonian_net: eqx.nn.MLP
    kinetic_net: eqx.nn.MLP | None
    dissipation_net: eqx.nn.MLP | None
    dissipation_param: Float[Array, " k"] | None
    # With friction coulomb: softplus^-1 of mu per (q, v) pair, standardised (:meth:`_coulomb`).
    friction_param: Float[Array, " d"] | None
    input_net: eqx.nn.MLP | None
    input_param: Float[Array, "n m"] | None
    # With overflow: the other coordinates' shares of the cut flow [n] (the overflowing one's
    # unused), then the gate's level and log k, standardised (:meth:`_overflowing`).
    overflow_param: Float[Array, " k"] | None
    J: Float[Array, "n n"]
    structure_net: eqx.nn.MLP | None  # with structure general: S(x)'s strictly upper entries (standardised)
    log_mass: Float[Array, " d"] | None  # with velocities: log M, one mass per (q, v) pair
    mass_param: Float[Array, " k"] | None  # with mass constant: L - I's lower triangle (standardised)
    mass_net: eqx.nn.MLP | None  # with mass configuration: L(q) - I's lower triangle (standardised)
    quadratic_factor: Float[Array, "n n"] | None  # with quadratic: L of Q = L L^T (standardised)
    quadratic_center: Float[Array, " n"] | None  # with quadratic: its center c (standardised)
    # With potential_harmonics: w of V's w . phi(q) on the angles' harmonics (:meth:`_harmonics`).
    potential_weight: Float[Array, " k"] | None
    # With hidden coordinates: the encoder of their start, W f + MLP(f) from the features f of
    # the first hidden_samples measured samples and inputs (standardised; :meth:`encoder_features`).
    encoder_weight: Float[Array, "h f"] | None
    encoder_net: eqx.nn.MLP | None
    units: UnitArrays | None  # the data's units (config.units is then UNITS_IN_MODEL)
    config: PHNNConfig = eqx.field(static=True)
    state_dim: int = eqx.field(static=True)
    control_dim: int = eqx.field(static=True)

    def __init__(self, config: PHNNConfig, *, J=None, key: PRNGKeyArray, units: UnitArrays | None = None):
        """``config.units`` as values (a :class:`Units`) become the model's ``units``; a config
        whose units are UNITS_IN_MODEL (a built model's) takes them as ``units``."""
        if isinstance(config.units, Units):
            config, own = split_units(config)
            units = own if units is None else units
        elif (config.units is UNITS_IN_MODEL) != (units is not None):
            raise ValueError("a PHNN has units as arrays exactly when its config's units are UNITS_IN_MODEL")
        self.units = units
        n, m = config.state_dim, config.control_dim
        self.config, self.state_dim, self.control_dim = config, n, m
        act = _ACTIVATIONS[config.activation]
        kh, kr, kg = jax.random.split(key, 3)

        def mlp(out, k, coordinates=tuple(range(n)), width=config.width, depth=config.depth):
            inputs = len(coordinates) + sum(i in config.angles for i in coordinates)  # an angle gives cos, sin
            return eqx.nn.MLP(inputs, out, width, depth, activation=act, key=k)

        if config.canonical_mass:  # H = v^T M v / 2 + V(q): the network is V's
            self.hamiltonian_net, self.kinetic_net = mlp("scalar", kh, config.positions), None
        elif config.hamiltonian == "separable":  # V(q) from hamiltonian_net, T(p) from kinetic_net
            kv, kt = jax.random.split(kh)
            self.hamiltonian_net = mlp("scalar", kv, config.positions)
            self.kinetic_net = mlp("scalar", kt, config.momenta)
        else:
            self.hamiltonian_net, self.kinetic_net = mlp("scalar", kh), None
        entries = len(config.dissipation_entries()[0])
        self.dissipation_net = mlp(entries, kr) if config.dissipation == "mlp" and entries else None
        # A constant L starts small and random: at L = 0 the gradient of L L^T vanishes.
        self.dissipation_param = (
            0.1 * jax.random.normal(kr, (entries,)) if config.dissipation == "constant" and entries else None
        )
        # mu = softplus(.) starts at FRICTION_MU_START (no key drawn: the other leaves are what
        # they were without friction); the linear start fits it with R's constants.
        mu_start = _softplus_inverse(FRICTION_MU_START)
        self.friction_param = jnp.full((n // 2,), mu_start) if config.friction == "coulomb" else None
        learned_input = not config.input_joints  # a known input map has no G to learn
        self.input_net = mlp(n * m, kg) if config.input == "mlp" and m > 0 and learned_input else None
        self.input_param = jnp.zeros((n, m)) if config.input == "constant" and learned_input else None
        # No key drawn: the other leaves are what they were without it. The linear start moves
        # the level to the top of the coordinate's range (phctl.training's start_overflow).
        overflow = (np.zeros(n), [OVERFLOW_LEVEL, np.log(1.0 / OVERFLOW_WIDTH)])
        self.overflow_param = jnp.asarray(np.concatenate(overflow)) if config.overflow else None
        # General: S(x)'s n(n-1)/2 strictly upper entries; none for n = 1, where J = 0.
        pairs = n * (n - 1) // 2
        general = config.structure == "general" and pairs > 0
        self.structure_net = mlp(pairs, jax.random.fold_in(kh, 2)) if general else None
        if config.structure == "general":
            J = np.zeros((n, n))  # the known part: none
        elif config.structure == "custom":
            if J is None:
                raise InvalidInputError("structure 'custom' needs J (structure_file J.npy)", param="structure_file")
            J = np.asarray(J, dtype=float)
            check_structure(J, n)
        else:
            J = canonical_structure(n, interleaved=config.structure == "interleaved")
        self.J = jnp.asarray(J, dtype=jnp.zeros(()).dtype)
        self.log_mass = jnp.zeros((n // 2,)) if config.velocities and config.mass == "diagonal" else None
        # L = I + the learned lower triangle: M = I (+ eps) at the start, in the standardised units.
        entries = (n // 2) * (n // 2 + 1) // 2
        self.mass_param = jnp.zeros((entries,)) if config.canonical_mass and config.mass == "constant" else None
        configuration = config.canonical_mass and config.mass == "configuration"
        # One hidden layer of mass_features features (0: width x depth, as stored before it).
        shape = (config.mass_features, 1) if config.mass_features else (config.width, config.depth)
        self.mass_net = mlp(entries, jax.random.fold_in(kh, 1), config.positions, *shape) if configuration else None
        # Q = I, c = 0 until a linear fit sets them (phctl.training.init_model with data).
        self.quadratic_factor = jnp.asarray(config.quadratic_mask() * np.eye(n)) if config.quadratic else None
        self.quadratic_center = jnp.zeros((n,)) if config.quadratic else None
        functions = len(harmonic_orders(n // 2)) - 1  # the constant function left out
        self.potential_weight = jnp.zeros((functions,)) if config.potential_harmonics else None
        if config.hidden:  # a key of its own: the other leaves draw what they drew before hidden existed
            features = encoder_size(config)
            self.encoder_weight = jnp.zeros((config.hidden, features))
            self.encoder_net = eqx.nn.MLP(
                features, config.hidden, config.width, config.depth, activation=act, key=jax.random.fold_in(key, 0x68)
            )
        else:
            self.encoder_weight, self.encoder_net = None, None

    @property
    def hidden(self) -> int:
        """How many of the state's coordinates (the last ones) no sensor measures."""
        return self.config.hidden

    @property
    def measured_dim(self) -> int:
        """The coordinates the data record (the state's first)."""
        return self.config.measured_dim

    def encoder_features(self, y: Float[Array, "k n"], u: Float[Array, "k1 m"]) -> Float[Array, " f"]:
        """The encoder's input: the first ``hidden_samples`` measured samples ``y`` and the inputs
        ``u`` of the transitions between them, standardised, in one vector."""
        n, k = self.measured_dim, self.config.hidden_samples
        units = self.units
        if units is not None:
            y = (y - units.center[:n].astype(y.dtype)) / units.scale[:n].astype(y.dtype)
            u = u / units.control_scale.astype(u.dtype)
        return jnp.concatenate([y[:k].reshape(-1), u[: k - 1].reshape(-1)])

    def encode_hidden(self, y: Float[Array, "k n"], u: Float[Array, "k1 m"]) -> Float[Array, " h"]:
        """The hidden coordinates at the first sample, as the encoder estimates them from the
        first ``hidden_samples`` measured samples ``y`` and the inputs ``u`` between them."""
        assert self.encoder_weight is not None
        assert self.encoder_net is not None
        f = self.encoder_features(y, u)
        z = self.encoder_weight.astype(f.dtype) @ f + self.encoder_net(f)
        units, n = self.units, self.measured_dim
        return z if units is None else units.center[n:].astype(z.dtype) + units.scale[n:].astype(z.dtype) * z

    def _standardised(self, x):
        """z = (x - center) / scale (x itself without units); angles keep center 0 and scale 1, so radians."""
        u = self.units
        return x if u is None else (x - u.center.astype(x.dtype)) / u.scale.astype(x.dtype)

    def _inputs(self, x, coordinates=None):
        """What a network sees of x (at ``coordinates``, default all): x itself unless some
        coordinates are angles."""
        angles = self.config.angles
        x = self._standardised(x)
        if coordinates is None:
            return x if not angles else _features(x, tuple(range(self.state_dim)), angles)
        return x[np.asarray(coordinates)] if not angles else _features(x, coordinates, angles)

    def network_inputs(self, x, coordinates=None):
        """What the networks see of x (at ``coordinates``, default all): standardised, each
        angle as its cos and sin (for fits of the networks' last layers, as the linkage start's)."""
        return self._inputs(x, coordinates)

    def hamiltonian(self, x):
        if self.config.canonical_mass:
            return self._linkage_hamiltonian(x)
        if self.kinetic_net is None:
            h = self.hamiltonian_net(self._inputs(x))
        else:
            h = self.hamiltonian_net(self._inputs(x, self.config.positions)) + self.kinetic_net(
                self._inputs(x, self.config.momenta)
            )
        if self.quadratic_factor is not None:
            h = h + self._quadratic(x)
        return h if self.units is None else self.units.energy_scale.astype(h.dtype) * h

    def _quadratic(self, x):
        """d^T L L^T d / 2, d = z - c in the standardised state z (x itself without units); an
        angle's entry of d is the chord 2 sin((z - c) / 2), and L has only its diagonal entry
        (``PHNNConfig.quadratic_mask``), so the angle adds l^2 (1 - cos(z - c)), exactly 2
        pi-periodic: a pendulum's potential, its quadratic near c."""
        assert self.quadratic_factor is not None
        assert self.quadratic_center is not None
        z = self._standardised(x)
        L = jnp.where(self.config.quadratic_mask(), self.quadratic_factor, 0).astype(x.dtype)
        d = z - self.quadratic_center.astype(x.dtype)
        if self.config.angles:
            angles = np.asarray(self.config.angles)
            d = d.at[angles].set(2 * jnp.sin(d[angles] / 2))
        w = L.T @ d
        return 0.5 * jnp.dot(w, w)

    def _linkage_hamiltonian(self, x):
        """v^T M(q) v / 2 + V(q), V = energy_scale (network + quadratic) of the standardised positions."""
        v = x[np.asarray(self.config.momenta)]
        return 0.5 * jnp.dot(v, self.mass_matrix(x) @ v) + self._potential(x)

    def _mass_scale(self, dtype):
        """K of M = K M_std K, k = sqrt(time_scale energy_scale / (s_q s_v)) per pair: the mass
        whose J entry is 1 in the standardised units, as ``_inverse_mass`` has it (1 without units)."""
        u = self.units
        d = self.state_dim // 2
        if u is None:
            return jnp.ones((d,), dtype)
        s_q, s_v = self._pairs(u.scale)
        return jnp.sqrt(u.time_scale * u.energy_scale / (s_q * s_v)).astype(dtype)

    def mass_matrix(self, x) -> Float[Array, "d d"]:
        """M(q) in the data's units, p = M v (any ``mass``; a function of the positions alone).
        Constant and configuration: K (L L^T + eps I) K with L = I + a learned lower triangle,
        symmetric positive definite by construction."""
        d = self.state_dim // 2
        if self.log_mass is not None:
            return jnp.diag(1.0 / self._inverse_mass().astype(x.dtype))
        if self.mass_net is not None:
            entries = self.mass_net(self._inputs(x, self.config.positions))
        elif self.mass_param is not None:
            entries = self.mass_param
        else:
            raise ValueError("mass_matrix needs a model with velocities")
        where = np.full((d, d), d * (d + 1) // 2, np.int32)  # a gather of the entries, as _lower_triangular
        where[np.tril_indices(d)] = np.arange(d * (d + 1) // 2)
        L = jnp.eye(d, dtype=x.dtype) + jnp.append(entries.astype(x.dtype), jnp.zeros((), x.dtype))[where]
        k = self._mass_scale(x.dtype)
        B = k[:, None] * L  # B B^T: exactly symmetric, as K L L^T K is not in floating point
        return B @ B.T + (MASS_EPS * jnp.square(k))[:, None] * np.eye(d)  # eps K^2 (a product, not a scatter)

    def _pairs(self, y):
        """(y's positions, y's velocities) along the first axis: two slices (canonical: the
        halves; interleaved: every other one), which trace and compile smaller than gathers."""
        d = self.state_dim // 2
        if self.config.structure == "interleaved":
            return y[0::2], y[1::2]
        return y[:d], y[d:]

    def _joined(self, yq, yv):
        """The inverse of :meth:`_pairs`: one concatenation (interleaved: a stack and a reshape)."""
        if self.config.structure == "interleaved":
            return jnp.stack([yq, yv], axis=1).reshape((-1, *yq.shape[1:]))
        return jnp.concatenate([yq, yv])

    @property
    def _constant_mass(self) -> bool:
        """Whether M does not depend on q: ``mass`` constant, or the linear start's stand-in for
        the mass network (its constant output, phctl.training's ``_as_constants``), whose D is zero."""
        return not isinstance(self.mass_net, eqx.nn.MLP)

    def _mass_and_derivative(self, x):
        """(M(q), D) with D_ij = sum_k dM_ik/dq_j v_k = d(M v)_i/dq_j: one forward pass per
        position, with M from the same pass. D is None for a constant M (zero: the terms it
        enters are left out of the program, not computed as zeros)."""
        xq, xv = self._pairs(x)
        if self._constant_mass:
            return self.mass_matrix(x), None

        def mass(positions):
            return self.mass_matrix(self._joined(positions, xv))

        eye = jnp.eye(len(xq), dtype=x.dtype)
        Ms, dMs = jax.vmap(lambda e: jax.jvp(mass, (xq,), (e,)))(eye)  # dMs[j] = dM/dq_j
        return Ms[0], jnp.einsum("jik,k->ij", dMs, xv)

    def _kinematics(self, x, mass=None):
        """(M^-1, A, P) at x for a canonical mass: A = d(M^-1 p)/dq at p = M v (-M^-1 D) and
        P = M^-1 M0, M0 = K^2 the standardised unit mass; ``mass``: (M, D) if known."""
        M, D = self._mass_and_derivative(x) if mass is None else mass
        Minv = _spd_inverse(M)
        A = None if D is None else -Minv @ D  # None: zero (a constant M)
        P = Minv * jnp.square(self._mass_scale(x.dtype))[None, :]
        return Minv, A, P

    def _potential(self, x):
        """V(q) = energy_scale (network + quadratic + harmonics) of the standardised positions."""
        h = self.hamiltonian_net(self._inputs(x, self.config.positions))
        if self.quadratic_factor is not None:
            h = h + self._quadratic(x)
        if self.potential_weight is not None:
            h = h + self._harmonics(x)
        return h if self.units is None else self.units.energy_scale.astype(h.dtype) * h

    def _harmonics(self, x):
        """w . phi(q): phi the angles' first harmonics and their products (``_harmonics``), of
        the positions, angles all (so in radians, standardised or not), without the constant:
        bounded by the sum of |w|."""
        assert self.potential_weight is not None
        positions = self.config.positions
        orders = harmonic_orders(len(positions))
        phi, _ = harmonic_values(x[np.asarray(positions)][None], orders, [True] * len(positions), xp=jnp)
        return jnp.dot(phi[0, 1:], self.potential_weight.astype(x.dtype))

    def _linkage_grad(self, x, mass):
        """grad H = (D^T v / 2 + grad V, M v) from (M, D): no derivative of the kinetic energy's network."""
        M, D = mass
        gq, _ = self._pairs(jax.grad(self._potential)(x))
        _, xv = self._pairs(x)
        return self._joined(gq if D is None else gq + 0.5 * D.T @ xv, M @ xv)

    def grad_hamiltonian(self, x):
        if not self.config.canonical_mass:
            return super().grad_hamiltonian(x)
        return self._linkage_grad(x, self._mass_and_derivative(x))

    def vector_field(self, x, u):
        if not self.config.canonical_mass:
            return super().vector_field(x, u)
        mass = self._mass_and_derivative(x)
        return self._linkage_field(x, self._linkage_grad(x, mass), u, self._kinematics(x, mass))

    def vector_field_and_power_violation(self, x, u):
        if not self.config.canonical_mass:
            return super().vector_field_and_power_violation(x, u)
        mass = self._mass_and_derivative(x)
        kinematics = self._kinematics(x, mass)
        h = self._linkage_grad(x, mass)
        f = self._linkage_field(x, h, u, kinematics)
        y = self._input_x(x).T @ self._to_canonical(h, kinematics)
        return f, jnp.dot(h, f) - jnp.dot(y, u)

    def _from_canonical(self, y, kinematics, inverse=None):
        """T~ y, T~ = [[I, 0], [A, P]]: (q, M0^-1 p) tangents to (q, v) ones; y [n] or [n, k].
        With ``inverse`` (M^-1) in P's place: T y, from (q, p)."""
        _, A, P = kinematics
        yq, yv = self._pairs(y)
        yv = (P if inverse is None else inverse) @ yv
        return self._joined(yq, yv if A is None else A @ yq + yv)

    def _to_canonical(self, h, kinematics, inverse=None):
        """T~^T h: efforts in x to efforts in (q, M0^-1 p); with ``inverse``, T^T h."""
        _, A, P = kinematics
        hq, hv = self._pairs(h)
        return self._joined(hq if A is None else hq + A.T @ hv, (P if inverse is None else inverse).T @ hv)

    @property
    def transforms_coupling(self) -> bool:
        return self.config.canonical_mass

    def efforts_to_canonical(self, x, h):
        """T^T h, T = [[I, 0], [A, M^-1]] the Jacobian of (q, p) -> (q, v): grad_(q, p) H."""
        if not self.config.canonical_mass:
            return h
        kinematics = self._kinematics(x)
        return self._to_canonical(h, kinematics, kinematics[0])

    def flows_from_canonical(self, x, f):
        """T f: a flow in (q, p) as one in (q, v)."""
        if not self.config.canonical_mass:
            return f
        kinematics = self._kinematics(x)
        return self._from_canonical(f, kinematics, kinematics[0])

    def _linkage_field(self, x, h, u, kinematics):
        """(J' - R') h + G' u with J' = T J T^T, R' = T~ R_x T~^T, G' = T~ G_x (docs/linkages.md)."""
        Minv, A, _ = kinematics
        hq, hv = self._pairs(h)
        # J' = [[0, M^-1], [-M^-1, A M^-1 - M^-1 A^T]]
        w = Minv @ hv
        f = self._joined(w, -Minv @ hq if A is None else -Minv @ hq + A @ w - Minv @ (A.T @ hv))
        flow = -(self._dissipation_x(x) @ self._to_canonical(h, kinematics)) + self._input_x(x) @ u
        return f + self._from_canonical(flow, kinematics)

    def vector_field_from_grad(self, x, h, u):
        if not self.config.canonical_mass:
            return super().vector_field_from_grad(x, h, u)
        return self._linkage_field(x, h, u, self._kinematics(x))

    def output_from_grad(self, x, h):
        if not self.config.canonical_mass:
            return super().output_from_grad(x, h)
        return self._input_x(x).T @ self._to_canonical(h, self._kinematics(x))

    def structure(self, x):
        if self.structure_net is not None:
            return self._general_structure(x)
        if self.config.canonical_mass:
            Minv, A, _ = self._kinematics(x)
            Jvv = jnp.zeros_like(Minv) if A is None else A @ Minv - Minv @ A.T
            rows = self._joined(jnp.zeros_like(Minv), -Minv), self._joined(Minv, Jvv)  # J's columns at q, at v
            return self._joined(rows[0].T, rows[1].T).T
        if self.log_mass is None:
            return jax.lax.stop_gradient(self.J)
        # (q, v) pairs: J = [[0, M^-1], [-M^-1, 0]], skew by construction.
        w = self._inverse_mass().astype(x.dtype)
        q, v = np.asarray(self.config.positions), np.asarray(self.config.momenta)
        return jnp.zeros((self.state_dim, self.state_dim), x.dtype).at[q, v].set(w).at[v, q].set(-w)

    def _general_structure(self, x):
        """J(x) = S(x) - S(x)^T, S = the strictly upper triangle of the network's output: in the
        data's units S s S / (time_scale energy_scale) with s in the standardised units, as R.
        The difference is the last operation, so J + J^T is exactly zero in floating point."""
        assert self.structure_net is not None
        n = self.state_dim
        rows, cols = np.triu_indices(n, 1)
        where = np.full((n, n), len(rows), np.int32)  # a gather, as _lower_triangular
        where[rows, cols] = np.arange(len(rows))
        entries = self.structure_net(self._inputs(x)).astype(x.dtype)
        S = jnp.append(entries, jnp.zeros((), x.dtype))[where]
        u = self.units
        if u is not None:
            scale = u.scale.astype(x.dtype)
            S = scale[:, None] * S * scale[None, :] / (u.time_scale * u.energy_scale).astype(x.dtype)
        return S - S.T

    def _inverse_mass(self):
        """M^-1 in the data's units. ``log_mass`` is the log of the mass in the standardised units
        (where every pair's J entry starts at 1, whatever the data's units): M^-1 = exp(-log_mass)
        s_q s_v / (time_scale energy_scale) per pair."""
        assert self.log_mass is not None
        w = jnp.exp(-self.log_mass)
        u = self.units
        if u is None:
            return w
        q, v = np.asarray(self.config.positions), np.asarray(self.config.momenta)
        return w * (u.scale[q] * u.scale[v] / (u.time_scale * u.energy_scale)).astype(w.dtype)

    @property
    def mass(self) -> Float[Array, " d"] | None:
        """With velocities, the learned diagonal mass M in the data's units (None otherwise)."""
        return None if self.log_mass is None else 1.0 / self._inverse_mass()

    def cholesky_factor(self, x) -> Float[Array, "n n"]:
        n = self.state_dim
        rows, cols = self.config.dissipation_entries()
        if self.dissipation_net is not None:
            return _lower_triangular(self.dissipation_net(self._inputs(x)), n, rows, cols)
        if self.dissipation_param is not None:
            return _lower_triangular(self.dissipation_param, n, rows, cols)
        return jnp.zeros((n, n), x.dtype)

    def dissipation(self, x):
        R = self._dissipation_x(x)
        if not self.config.canonical_mass:
            return R
        k = self._kinematics(x)
        return self._from_canonical(self._from_canonical(R, k).T, k)

    def _dissipation_x(self, x):
        """R as learned: in the measured (q, v) with a diagonal mass, in (q, M0^-1 p) with a canonical one."""
        L = self.cholesky_factor(x)
        u = self.units
        if self.friction_param is not None:
            return self._with_coulomb(x, L)
        if u is None:
            return L @ L.T
        L = u.scale.astype(x.dtype)[:, None] * L  # S r S / (time_scale energy_scale), r = L L^T
        return (L @ L.T) / (u.time_scale * u.energy_scale).astype(x.dtype)

    def _coulomb(self, x) -> Float[Array, " d"]:
        """mu >= 0 of the Coulomb term, standardised."""
        assert self.friction_param is not None
        return jax.nn.softplus(self.friction_param.astype(x.dtype))

    def _with_coulomb(self, x, L):
        """S (L L^T + diag(c)) S / (time_scale energy_scale), c_i = mu_i / sqrt(z_i^2 + delta_i^2) on
        the velocities (z = v / s_v), 0 elsewhere: PSD, as a PSD matrix plus a non-negative diagonal."""
        mu, delta = self._coulomb(x), FRICTION_DELTA
        v = np.asarray(self.config.momenta)
        u = self.units
        z = x[v] if u is None else x[v] / u.scale[v].astype(x.dtype)
        c = jnp.zeros((self.state_dim,), x.dtype).at[v].set(mu / jnp.sqrt(jnp.square(z) + delta**2))
        if u is None:
            return L @ L.T + jnp.diag(c)
        s = u.scale.astype(x.dtype)
        L = s[:, None] * L
        return (L @ L.T + jnp.diag(jnp.square(s) * c)) / (u.time_scale * u.energy_scale).astype(x.dtype)

    def coulomb_friction(self) -> tuple[np.ndarray, np.ndarray] | None:
        """With friction coulomb, (mu, delta) [d] in the data's units (delta: FRICTION_DELTA times
        the velocity's scale, a choice): joint i's friction torque is
        mu_i v_i / sqrt(v_i^2 + delta_i^2), its term in R on the momentum p = M v (R_p) mu_i /
        sqrt(v_i^2 + delta_i^2) (for a diagonal mass, at the learned H's kinetic part M v^2 / 2);
        in the scale of H and M (c mu without a known input map). None without friction. On the host."""
        if self.friction_param is None:
            return None
        mu = np.logaddexp(0.0, np.asarray(self.friction_param, np.float64))  # softplus
        delta = FRICTION_DELTA
        q, v = np.asarray(self.config.positions), np.asarray(self.config.momenta)
        u = self.units
        s_q, s_v = (
            (np.ones(len(v)), np.ones(len(v))) if u is None else (np.asarray(u.scale, np.float64)[i] for i in (q, v))
        )
        te = 1.0 if u is None else float(u.time_scale) * float(u.energy_scale)
        # The momentum's mass m0 (R_p = m0 R_v m0): the learned diagonal mass, or the standardised
        # unit mass K^2 = te / (s_q s_v) of a canonical one (R on (q, M0^-1 p)).
        m0 = np.asarray(1.0 / self._inverse_mass(), np.float64) if self.log_mass is not None else te / (s_q * s_v)
        # R_v = s_v^2 mu / sqrt(v^2 / s_v^2 + delta^2) / te = s_v^3 mu / sqrt(v^2 + (s_v delta)^2) / te
        return np.square(m0) * s_v**3 * mu / te, s_v * delta

    def input_matrix(self, x):
        G = self._input_x(x)
        if not self.config.canonical_mass:
            return G
        return self._from_canonical(G, self._kinematics(x))

    def _input_x(self, x):
        """G as learned (or known), in the coordinates of ``_dissipation_x``."""
        n, m = self.state_dim, self.control_dim
        joints = self.config.input_joints
        if joints:  # a force on each joint's momentum: G = E in (q, p), M0^-1 E in (q, M0^-1 p)
            E = np.zeros((n, m))
            E[np.asarray(joints), np.arange(m)] = 1.0
            G = jnp.asarray(E, x.dtype)  # a constant of the program, not a scatter into zeros
            if not self.config.canonical_mass:  # a diagonal mass: dv/dt = M^-1 u
                return (
                    G
                    * jnp.zeros((n,), x.dtype)
                    .at[np.asarray(self.config.momenta)]
                    .set(self._inverse_mass().astype(x.dtype))
                    .at[np.asarray(self.config.positions)]
                    .set(1.0)[:, None]
                )
            k = self._mass_scale(x.dtype)
            return G * self._joined(jnp.ones_like(k), 1.0 / jnp.square(k))[:, None]
        if self.input_net is not None:
            G = self.input_net(self._inputs(x)).reshape(n, m)
        elif self.input_param is not None:
            G = self.input_param
        else:
            return jnp.zeros((n, m), x.dtype)
        if self.overflow_param is not None:
            G = self._overflowing(x, G)
        u = self.units
        if u is not None:  # S g / (time_scale control_scale)
            G = G * (u.scale[:, None] / (u.time_scale * u.control_scale)[None, :]).astype(G.dtype)
        if self.config.input_on == "all":
            return G
        rows = np.zeros((n, 1), bool)
        rows[list(self.config.coordinates("input_on"))] = True
        return jnp.where(rows, G, 0)

    def overflow_gate(self, x):
        """The overflow's gate s(x) in [0, 1]: the share of the inputs' flow into the overflowing
        coordinate that is cut (0 below its top, 1 above). None without an overflow."""
        if self.config.overflow_index is None or self.overflow_param is None:
            return None
        return self._gate(x)

    def _gate(self, x):
        i = self.config.overflow_index
        assert i is not None
        assert self.overflow_param is not None
        p = self.overflow_param.astype(x.dtype)
        return jax.nn.sigmoid(jnp.exp(p[-1]) * (self._standardised(x)[i] - p[-2]))

    def _overflowing(self, x, G):
        """G (standardised) with row i, the overflowing coordinate's, cut to (1 - s) G_i and s G_i
        routed to every other row j by its learned share a_j: G + s (a - e_i) G_i."""
        i = self.config.overflow_index
        assert i is not None
        assert self.overflow_param is not None
        s = self._gate(x)
        others = np.arange(self.state_dim) != i
        route = jnp.where(others, self.overflow_param[: self.state_dim].astype(G.dtype), -1.0)
        return G + s * route[:, None] * G[i][None, :]

    def overflow_values(self) -> dict | None:
        """The overflow's learned pieces on the host: its coordinate, level and gate width in
        the coordinate's own units, and each coordinate's share of the cut flow in the data's
        units (dx_j/dt gains share_j times the flow cut from dx_i/dt; the overflowing one's 0).
        None without one."""
        i = self.config.overflow_index
        if i is None or self.overflow_param is None:
            return None
        p = np.asarray(self.overflow_param, np.float64)
        n = self.state_dim
        center, scale = (np.zeros(n), np.ones(n)) if self.units is None else (
            np.asarray(self.units.center, np.float64), np.asarray(self.units.scale, np.float64))  # fmt: skip
        shares = np.where(np.arange(n) == i, 0.0, p[:n] * scale / scale[i])
        return {
            "coordinate": i,
            "level": float(center[i] + scale[i] * p[-2]),
            "width": float(scale[i] / np.exp(p[-1])),
            "shares": [float(v) for v in shares],
        }


def encoder_size(config: PHNNConfig) -> int:
    """The length of the encoder's input: ``hidden_samples`` measured samples and the inputs between them."""
    k = config.hidden_samples
    return k * config.measured_dim + (k - 1) * config.control_dim


def trainable_filter(model: PHNN):
    """Which leaves the optimiser updates: every array but the known J and the data's units."""
    spec = jax.tree_util.tree_map(eqx.is_inexact_array, model)
    spec = eqx.tree_at(lambda m: m.J, spec, replace=False)
    if model.units is None:
        return spec
    return eqx.tree_at(lambda m: m.units, spec, replace=jax.tree_util.tree_map(lambda _: False, model.units))

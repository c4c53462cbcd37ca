"""A PHNN's configuration and its data's units: plain data, validated on construction, stored
as JSON. NumPy only, so that the command line reads its defaults without importing JAX."""

from __future__ import annotations

import dataclasses
from typing import Any, Literal, get_args

import numpy as np

from ..errors import InvalidInputError, UsageError

DissipationKind = Literal["mlp", "constant", "none"]
InputKind = Literal["constant", "mlp", "none"]
PairedStructure = Literal["canonical", "interleaved"]  # J from (q, p) pairs; "custom": J given
# "general": J(x) = S(x) - S(x)^T learned, for parts without (q, p) pairs (docs/general.md).
StructureKind = Literal[PairedStructure, "custom", "general"]
PAIRED_STRUCTURES: tuple[str, ...] = get_args(PairedStructure)
ChosenStructure = Literal[PairedStructure, "general"]  # what --structure names (custom: --structure-file)
HamiltonianKind = Literal["general", "separable"]
ActivationKind = Literal["tanh", "softplus", "relu", "gelu"]
# With velocities, the mass M in p = M v: one constant per (q, v) pair, a full constant SPD
# matrix, or M(q) = L(q) L(q)^T + eps I from a network of the positions (docs/linkages.md).
MassKind = Literal["diagonal", "constant", "configuration"]
# With velocities, a term of R on each joint's momentum besides the learned R: none, or a smooth
# Coulomb friction mu_i / sqrt(v_i^2 + delta_i^2), mu_i >= 0 learned (docs/linkages.md).
FrictionKind = Literal["none", "coulomb"]
# How training treats the data's units (see phctl.workflows.train): standardise, raw, or
# auto (standardise where the values are far from order one).
UnitsMode = Literal["auto", "standardise", "raw"]


@dataclasses.dataclass(frozen=True)
class Units:
    """The units of a model's training data, which its networks divide out (docs/units.md).

    The networks see z = (x - center) / scale and model the standardised dynamics in the
    time t / time_scale under the inputs u / control_scale, and the model is
    port-Hamiltonian in the user's units with the user's J: H(x) = energy_scale h(z),
    R(x) = S r(z) S / (time_scale energy_scale), G(x) = S g(z) / (time_scale control_scale),
    S = diag(scale). ``energy_scale`` makes the standardised structure
    time_scale energy_scale S^-1 J S^-1 of order one, so H carries the energy's units.
    """

    center: tuple[float, ...]
    scale: tuple[float, ...]
    control_scale: tuple[float, ...]
    time_scale: float
    energy_scale: float

    def __post_init__(self):
        for field in ("center", "scale", "control_scale"):
            object.__setattr__(self, field, tuple(float(v) for v in getattr(self, field)))
        object.__setattr__(self, "time_scale", float(self.time_scale))
        object.__setattr__(self, "energy_scale", float(self.energy_scale))
        positive = [*self.scale, *self.control_scale, self.time_scale, self.energy_scale]
        if not all(np.isfinite(v) and v > 0 for v in positive) or not all(np.isfinite(self.center)):
            raise InvalidInputError("units: scales must be finite and positive, and the center finite")

    @classmethod
    def of_data(
        cls,
        states: np.ndarray,
        rates: np.ndarray,
        controls: np.ndarray | None,
        J: np.ndarray,
        angles: tuple[int, ...] = (),
    ) -> tuple[Units, tuple[int, ...]]:
        """The units of training data: ``states`` [S, n] (every valid sample), ``rates`` [T, n]
        (finite differences over each transition), ``controls`` [T, m] or None, the model's J
        and its angle coordinates (which keep radians). Returns (units, the coordinates that do
        not vary, which keep scale 1)."""
        center, scale = states.mean(0), states.std(0)
        constant = tuple(int(i) for i in np.flatnonzero(~(scale > 0)))
        scale = np.where(scale > 0, scale, 1.0)
        for i in angles:
            center[i], scale[i] = 0.0, 1.0
        rate = rates.std(0)
        moving = rate > 0  # a constant coordinate has no rate either
        time_scale = float(np.exp(np.mean(np.log(scale[moving] / rate[moving])))) if moving.any() else 1.0
        control = np.ones(0) if controls is None else np.sqrt(np.mean(np.square(controls), axis=0))
        control = np.where(control > 0, control, 1.0)
        i, j = np.nonzero(J)
        size = np.abs(J[i, j]) / (scale[i] * scale[j])  # J's entries in standardised units, per time_scale
        energy_scale = 1.0 / (time_scale * float(np.exp(np.mean(np.log(size))))) if size.size else 1.0 / time_scale
        return cls(tuple(center), tuple(scale), tuple(control), time_scale, energy_scale), constant


class _UnitsInModel:
    """``PHNNConfig.units`` of a built PHNN with units: their values are arrays of the model
    (``PHNN.units``), not constants of its static config, so that a program compiled for one
    recording's units serves every recording of the same shapes. Read them with
    :func:`phctl.models.units_of`; reading them here fails loudly instead of giving None."""

    _instance: _UnitsInModel | None = None

    def __new__(cls):
        if cls._instance is None:
            cls._instance = super().__new__(cls)
        return cls._instance

    def __reduce__(self):  # copies (dataclasses.replace, deepcopy, pickle) are the one marker
        return (_UnitsInModel, ())

    def __repr__(self) -> str:
        return "<units: arrays of the model>"

    def __getattr__(self, name: str):
        if name.startswith("__"):
            raise AttributeError(name)
        raise AttributeError(
            f"a built PHNN keeps its units as arrays: read phctl.models.units_of(model), not config.units.{name}"
        )


UNITS_IN_MODEL = _UnitsInModel()
# The features of M(q)'s network, one hidden layer (PHNNConfig.mass_features's default). On the
# scipy arm of tests/test_linkages.py (12 held-out runs, 5 network seeds, `--steps 1`), rollouts
# over 0.5 s are 1.85 times the true model's (median) with M(q)'s network like the others (2 x
# 32), 1.04 at 2 x 128 and 1.02 with one layer of 128 features, the cheapest
# (benchmarks/README.md, "M(q)'s features").
MASS_FEATURES = 128


@dataclasses.dataclass(frozen=True)
class PHNNConfig:
    """Everything needed, with the leaves, to rebuild a PHNN (stored as JSON)."""

    state_dim: int
    control_dim: int
    width: int = 32
    depth: int = 2
    activation: ActivationKind = "tanh"
    dissipation: DissipationKind = "mlp"
    input: InputKind = "constant"
    structure: StructureKind = "canonical"
    hamiltonian: HamiltonianKind = "general"
    # Coordinates R acts on: "momenta" (the p of each (q, p) pair), "all", or 0-based
    # indices "1,3". "auto" resolves to momenta for a canonical or interleaved J and to
    # all for a custom one. Objects stored before these fields existed load as
    # dissipation_on="all", dissipation_diagonal=False, input_on="all", general H.
    dissipation_on: str = "auto"
    dissipation_diagonal: bool = False
    input_on: str = "all"
    # State coordinates that are angles ("0" or "0,2"; "" none): every network sees their
    # cos and sin instead, so the learned H, R and G are 2 pi-periodic in them (a pendulum
    # that swings over the top). Left out of the stored JSON when empty.
    periodic: str = ""
    # The second coordinate of each (q, v) pair is a velocity, not a momentum: the model learns
    # a constant diagonal mass M > 0 and J = [[0, M^-1], [-M^-1, 0]] (docs/velocities.md).
    # Left out of the stored JSON when False.
    velocities: bool = False
    # With velocities: the mass in p = M v (MassKind). "diagonal" is the form above; "constant"
    # (a full SPD M) and "configuration" (M(q)) make the model port-Hamiltonian in (q, p) with
    # H = v^T M v / 2 + V(q), carried to the measured (q, v) by x = phi(q, p) (docs/linkages.md).
    # Left out of the stored JSON when "diagonal" (every model stored before it).
    mass: MassKind = "diagonal"
    # With velocities: a known input map, the velocity coordinate each input's force drives
    # (state indices, one per input, in the inputs' order: "2,3"); G is then M^-1 on those
    # rows and not learned, and the force's known unit fixes the common scale of H, M and R.
    # "" (the default): G is learned. Left out of the stored JSON when "".
    input_map: str = ""
    # With velocities: "coulomb" adds diag(mu_i / sqrt(v_i^2 + delta_i^2)) to R on each velocity's
    # momentum (smooth Coulomb friction, R growing as |v| goes to 0), mu_i >= 0 learned, delta_i 5%
    # of the velocity's scale (phctl.models._phnn.FRICTION_DELTA). Left out of the stored JSON at "none".
    friction: FrictionKind = "none"
    # With mass configuration and every position an angle: V(q) = energy_scale (network +
    # quadratic + w . phi(q)), phi the angles' first harmonics and their products of two
    # (phctl.models._harmonics), bounded; the linkage start puts its fitted V there exactly
    # (docs/linkages.md). None (the default): on exactly then. Left out of the stored JSON when
    # False (every model stored before it).
    potential_harmonics: bool | None = None
    # With mass configuration: M(q)'s network (mass_net) is one hidden layer of this many
    # features of the positions, whose last layer the linkage start fits by least squares, so
    # that more of them fit M(q) closer (docs/linkages.md). 0: an MLP like the others (width,
    # depth), every model stored before the field; left out of the stored JSON at 0. None (the
    # default): MASS_FEATURES with mass configuration, 0 elsewhere.
    mass_features: int | None = None
    # H = (z - c)^T Q (z - c) / 2 + MLP(z) in the standardised state z, with Q = L L^T PSD and
    # the center c learned, started at the data's best linear port-Hamiltonian model
    # (phctl.training.init_model with data; docs/quadratic.md). Angles are left out of the
    # quadratic, and with a separable H it has no (q, p) cross terms. On by default (phctl
    # train's default too); left out of the stored JSON when False, and a stored config
    # without it is a model of before, without it (LATER_FIELDS).
    quadratic: bool = True
    # Hidden coordinates: the model's state is the data's measured coordinates followed by this
    # many unmeasured ones (state_dim counts both). Each rollout's hidden start is estimated from
    # its first ``hidden_samples`` measured samples and inputs, by an encoder (a linear map and
    # an MLP, leaves of the model) refined by Gauss-Newton on those samples (docs/hidden.md).
    # Both left out of the stored JSON at 0 and 16: a model of before has no hidden coordinates.
    hidden: int = 0
    hidden_samples: int = 16
    # A store that overflows (a tank's top): the 0-based state index of one coordinate whose
    # learned input flow is cut by a sharp gate s = sigmoid(k (z - level)) of its standardised
    # value z, the cut flow routed to the other coordinates by learned shares (in the sharp limit:
    # held at the top, the excess spilling on). level and k are learned, started by the linear start
    # at the top of the coordinate's range (docs/general.md, "Overflow"). G stays any input
    # matrix, so passivity holds as before. "" (the default): none; left out of the stored JSON then.
    overflow: str = ""
    # The training data's units, divided out before the networks (None: they see the raw
    # values, as every model stored before units existed). Left out of the JSON when None.
    # A built PHNN's own config holds UNITS_IN_MODEL instead, its units being arrays of the
    # model (phctl.models.units_of reads them).
    units: Units | _UnitsInModel | None = None

    def __post_init__(self):
        if self.state_dim < 1:
            raise InvalidInputError("a PHNN needs a state dimension of at least 1")
        if self.control_dim < 0:
            raise InvalidInputError("control dimension must be >= 0")
        if self.width < 1:
            raise UsageError(f"width must be >= 1 (hidden units per layer), got {self.width}", param="width")
        if self.depth < 0:
            raise UsageError(f"depth must be >= 0 (hidden layers), got {self.depth}", param="depth")
        for field, kind in (
            ("activation", ActivationKind),
            ("dissipation", DissipationKind),
            ("input", InputKind),
            ("structure", StructureKind),
            ("hamiltonian", HamiltonianKind),
            ("mass", MassKind),
            ("friction", FrictionKind),
        ):
            allowed = get_args(kind)
            if getattr(self, field) not in allowed:
                raise UsageError(
                    f"{field} must be one of {', '.join(allowed)}, got {getattr(self, field)!r}", param=field
                )
        self._check_hidden()
        _check_pairs(self)
        on = "momenta" if self.dissipation_on == "auto" and self.structure in PAIRED_STRUCTURES else self.dissipation_on
        on = "all" if on == "auto" else on
        # Frozen: normalise through object.__setattr__, so one model has one config (and one hash).
        object.__setattr__(self, "dissipation_on", _normalise_coordinates(on, self, "dissipation_on"))
        object.__setattr__(self, "input_on", _normalise_coordinates(self.input_on, self, "input_on"))
        object.__setattr__(self, "dissipation_diagonal", bool(self.dissipation_diagonal))
        object.__setattr__(self, "periodic", _normalise_indices(self.periodic, self.state_dim, "periodic"))
        object.__setattr__(self, "velocities", bool(self.velocities))
        object.__setattr__(self, "quadratic", bool(self.quadratic))
        if self.velocities and self.structure == "custom":
            raise UsageError(
                "velocities needs (q, v) pairs, a canonical or interleaved J; a J from a file has no mass to learn",
                param=("velocities", "structure_file"),
            )
        self._normalise_mass()
        self._check_overflow()
        if isinstance(self.units, dict):  # as stored
            object.__setattr__(self, "units", Units(**self.units))
        if isinstance(self.units, Units) and (
            len(self.units.scale) != self.state_dim or len(self.units.control_scale) != self.control_dim
        ):
            raise InvalidInputError("units: one scale per state coordinate and per input are needed")

    def _check_hidden(self) -> None:
        """``hidden`` and ``hidden_samples``: whole numbers, a total the structure allows (a flag's value: exit 2)."""
        for field, least in (("hidden", 0), ("hidden_samples", 1)):
            object.__setattr__(self, field, whole_number(field, getattr(self, field), least))
        if not self.hidden:
            return
        if self.hidden >= self.state_dim:
            raise InvalidInputError("a model with hidden coordinates needs at least one measured coordinate")
        if self.velocities:
            self._check_hidden_velocities()
        if self.structure in ("canonical", "interleaved") and self.state_dim % 2:
            raise UsageError(
                f"hidden {self.hidden} makes {self.state_dim} state coordinates ({self.measured_dim} measured), "
                f"but a {self.structure} J needs an even number (q, p pairs): give hidden "
                f"{' or '.join(str(h) for h in (self.hidden - 1, self.hidden + 1) if h > 0)}, "
                "learn J with structure general, or give J from a file with --structure-file",
                param=("hidden", "structure"),
            )
        if self.angles and max(self.angles) >= self.measured_dim:
            raise UsageError("periodic names measured coordinates only, not hidden ones", param=("periodic", "hidden"))

    def _check_hidden_velocities(self) -> None:
        """With velocities the hidden coordinates are the measured positions' velocities, which
        a mass of its own (constant or configuration: dq/dt = v exactly) makes the velocities
        themselves (docs/hidden.md, "Velocities")."""
        if self.hidden != self.measured_dim or self.structure == "interleaved":
            raise UsageError(
                f"with velocities the hidden coordinates are the velocities of the measured positions: give hidden "
                f"{self.measured_dim} for data of {self.measured_dim} positions (got hidden {self.hidden})"
                + (", and a canonical structure (positions first)" if self.structure == "interleaved" else ""),
                param=("hidden", "velocities"),
            )
        if self.mass == "diagonal":
            raise UsageError(
                "hidden velocities need --mass constant or configuration (then dq/dt = v exactly, and the hidden "
                "coordinates are the velocities)",
                param=("hidden", "mass"),
            )

    def _check_overflow(self) -> None:
        """``overflow``: '' or one state index, of a model whose input matrix is learned."""
        text = str(self.overflow).strip()
        if not text:
            object.__setattr__(self, "overflow", "")
            return
        indices = _state_indices(text, self.state_dim, "overflow", "one 0-based state index", param="overflow")
        if len(indices) != 1 or "," in text:
            raise UsageError(f"overflow names one coordinate (a store with a top), got {text!r}", param="overflow")
        for wrong, why in (
            (self.control_dim == 0, "the data have no inputs: an overflow cuts an input's flow"),
            (self.input == "none", "input none learns no input matrix to gate; give --input constant or mlp"),
            (bool(self.input_map), "a known input map (input_map) has no learned flow to gate"),
            (self.canonical_mass, "a linkage's inputs are forces on its momenta, not flows into a store"),
        ):
            if wrong:
                raise UsageError(f"overflow {text}: {why}", param="overflow")
        if indices[0] not in self.coordinates("input_on"):
            raise UsageError(
                f"overflow {indices[0]} gates the inputs' flow into that coordinate, but input_on "
                f"{self.input_on!r} leaves it out",
                param=("overflow", "input_on"),
            )
        object.__setattr__(self, "overflow", str(indices[0]))

    @property
    def overflow_index(self) -> int | None:
        """The ``overflow`` coordinate's index, or None."""
        return int(self.overflow) if self.overflow else None

    @property
    def measured_dim(self) -> int:
        """The coordinates the data record: the state's first ``state_dim - hidden``."""
        return self.state_dim - self.hidden

    def _normalise_mass(self) -> None:
        """Check ``mass`` and ``input_map`` against ``velocities``; a full mass's inputs act on the momenta."""
        if self.mass != "diagonal" and not self.velocities:
            raise UsageError(
                f"mass {self.mass!r} is the mass of measured velocities: give velocities too (--velocities)",
                param=("mass", "velocities"),
            )
        object.__setattr__(self, "input_map", _normalise_input_map(self))
        if self.friction != "none" and not self.velocities:
            raise UsageError(
                f"friction {self.friction!r} acts on measured joint velocities: give velocities too (--velocities)",
                param=("friction", "velocities"),
            )
        if self.canonical_mass and self.input_on == "all":  # forces act on the momenta: dq/dt = v exactly
            object.__setattr__(self, "input_on", "momenta")
        angles = self.velocities and self.mass == "configuration" and set(self.positions) <= set(self.angles)
        if self.potential_harmonics is None:
            object.__setattr__(self, "potential_harmonics", angles)
        elif self.potential_harmonics and not angles:
            raise UsageError(
                "potential_harmonics needs mass configuration with every position among the periodic "
                "coordinates: the harmonics of a coordinate that is not an angle would leave V unbounded below",
                param=("potential_harmonics", "periodic"),
            )
        object.__setattr__(self, "potential_harmonics", bool(self.potential_harmonics))
        configuration = self.velocities and self.mass == "configuration"
        if self.mass_features is None:
            object.__setattr__(self, "mass_features", MASS_FEATURES if configuration else 0)
        elif self.mass_features < 0:
            raise UsageError(f"mass_features must be >= 0 (the hidden features of M(q)'s network), got {self.mass_features}",
                             param="mass_features")  # fmt: skip
        elif self.mass_features and not configuration:
            raise UsageError(
                "mass_features are the features of M(q)'s network, which only velocities with mass configuration have",
                param=("mass_features", "velocities", "mass"),
            )

    @property
    def canonical_mass(self) -> bool:
        """Whether the model is port-Hamiltonian in (q, p), p = M v, with a full mass M (constant
        or M(q)), carried to the measured (q, v): its composition goes through that map."""
        return self.velocities and self.mass != "diagonal"

    @property
    def input_joints(self) -> tuple[int, ...]:
        """The ``input_map``'s state indices, one per input (empty: G is learned)."""
        return tuple(int(i) for i in self.input_map.split(",")) if self.input_map else ()

    @property
    def positions(self) -> tuple[int, ...]:
        """The q coordinates of the (q, p) pairs (for a custom J: the first half of the state)."""
        n, d = self.state_dim, self.state_dim // 2
        return tuple(range(0, n, 2)) if self.structure == "interleaved" else tuple(range(d))

    @property
    def momenta(self) -> tuple[int, ...]:
        """The p coordinates of the (q, p) pairs (for a custom J: the second half of the state)."""
        return tuple(i for i in range(self.state_dim) if i not in self.positions)

    def coordinates(self, field: str) -> tuple[int, ...]:
        """The state indices that ``dissipation_on`` or ``input_on`` names."""
        value = getattr(self, field)
        if value == "all":
            return tuple(range(self.state_dim))
        if value == "momenta":
            return self.momenta
        return tuple(int(i) for i in value.split(",")) if value else ()

    def dissipation_entries(self) -> tuple[np.ndarray, np.ndarray]:
        """(rows, cols) of L's free entries, in np.tril_indices order."""
        on = set(self.coordinates("dissipation_on"))
        rows, cols = np.tril_indices(self.state_dim)
        keep = np.array(
            [r in on and c in on and (r == c or not self.dissipation_diagonal) for r, c in zip(rows, cols)], dtype=bool
        )
        return rows[keep], cols[keep]

    def quadratic_mask(self) -> np.ndarray:
        """[n, n] bool: the entries of the quadratic's factor L that may be non-zero (lower
        triangular; an angle's diagonal entry only; no (q, p) entry with a separable H; with a
        full mass, V's of q alone). An angle enters by its chord (:meth:`PHNN._quadratic`)."""
        n = self.state_dim
        mask = np.tril(np.ones((n, n), bool))
        for i in self.angles:  # an angle's chord alone: its square is 2 (1 - cos), 2 pi-periodic; a product is not
            mask[i, :] = mask[:, i] = False
            mask[i, i] = True
        if self.hamiltonian == "separable":
            q = np.isin(np.arange(n), self.positions)
            mask &= q[:, None] == q[None, :]
        if self.canonical_mass:  # the kinetic energy is v^T M v / 2: the quadratic is V's, of q alone
            q = np.isin(np.arange(n), self.positions)
            mask &= q[:, None] & q[None, :]
        return mask

    @property
    def angles(self) -> tuple[int, ...]:
        """The ``periodic`` coordinates."""
        return tuple(int(i) for i in self.periodic.split(",")) if self.periodic else ()

    def to_json(self) -> dict:
        if self.units is UNITS_IN_MODEL:
            raise ValueError(
                "a built PHNN's config has no unit values: store dataclasses.replace(config, units=units_of(model))"
            )
        fields = dataclasses.asdict(self)
        for field, (before, omitted) in LATER_FIELDS.items():
            if omitted and fields[field] == before:  # configs from before the field hash as they did
                del fields[field]
        if "units" in fields:
            fields["units"] = {k: list(v) if isinstance(v, tuple) else v for k, v in fields["units"].items()}
        return fields


# The fields added after the first stored format: what a stored config without one meant (a
# default since changed, such as quadratic's, must say so here), and whether to_json leaves the
# field out at that value, so that the configs of before keep their bytes and hashes.
LATER_FIELDS: dict[str, tuple[Any, bool]] = {
    "hamiltonian": ("general", False),
    "dissipation_on": ("all", False),
    "dissipation_diagonal": (False, False),
    "input_on": ("all", False),
    "periodic": ("", True),
    "velocities": (False, True),
    "mass": ("diagonal", True),
    "input_map": ("", True),
    "friction": ("none", True),
    "potential_harmonics": (False, True),
    "mass_features": (0, True),
    "quadratic": (False, True),
    "hidden": (0, True),
    "hidden_samples": (16, True),
    "overflow": ("", True),
    "units": (None, True),
}
# A stored config read with these first (phctl.io.models): the model it was when written.
LEGACY_CONFIG = {field: before for field, (before, _) in LATER_FIELDS.items()}
# PHNNConfig's fields that the data set, not the user's choice of form.
DATA_FIELDS = ("state_dim", "control_dim", "units")


@dataclasses.dataclass(frozen=True)
class ModelForm:
    """A PHNN's form as the user chose it: :class:`PHNNConfig`'s fields but those the data set
    (``DATA_FIELDS``), each None where not chosen: PHNNConfig's default, or what a kind's
    training form sets (``phctl train --structure-of``). The command line builds one;
    :meth:`config` is the PHNNConfig for data of given dimensions, which checks the values.
    One default is the form's own: with hidden coordinates and ``structure="general"``, G(x) is
    an MLP (``input="mlp"``), which can redirect an input as a tank's overflow does; on the
    cascaded tanks it lowered the validation error in each of three seeds
    (benchmarks/README.md, "Restarts and a learned G(x) on the tanks")."""

    width: int | None = None
    depth: int | None = None
    activation: ActivationKind | None = None
    dissipation: DissipationKind | None = None
    input: InputKind | None = None
    structure: StructureKind | None = None
    hamiltonian: HamiltonianKind | None = None
    dissipation_on: str | None = None
    dissipation_diagonal: bool | None = None
    input_on: str | None = None
    periodic: str | None = None
    velocities: bool | None = None
    mass: MassKind | None = None
    input_map: str | None = None
    friction: FrictionKind | None = None
    potential_harmonics: bool | None = None
    mass_features: int | None = None
    quadratic: bool | None = None
    hidden: int | None = None
    hidden_samples: int | None = None
    overflow: str | None = None

    def chosen(self) -> dict[str, Any]:
        """The fields chosen (not None), by name."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self) if getattr(self, f.name) is not None}

    def config(self, state_dim: int, control_dim: int, units: Units | None = None) -> PHNNConfig:
        """``state_dim`` is the data's (measured) dimension; ``hidden`` coordinates are added to it."""
        if self.hidden_samples is not None and not self.hidden:
            raise UsageError(
                "hidden_samples needs hidden N: it counts the samples that estimate the start of the N coordinates",
                param=("hidden_samples", "hidden"),
            )
        chosen = self.chosen()
        hidden = chosen.get("hidden", 0)
        if isinstance(hidden, (int, np.integer)) and not isinstance(hidden, bool) and hidden > 0:
            state_dim += int(hidden)
            if self.structure == "general":
                chosen.setdefault("input", "mlp")
        if self.mass is not None and not self.velocities:  # even "diagonal", chosen, says velocities were meant
            raise UsageError(
                f"mass {self.mass!r} is the mass of measured velocities: give velocities too (--velocities)",
                param=("mass", "velocities"),
            )
        if self.mass in ("constant", "configuration"):  # H = v^T M v / 2 + V(q), forces on the momenta
            for field, value in (
                ("hamiltonian", self.hamiltonian),
                ("input_on", "all" if self.input_on == "all" else None),
            ):
                if value is not None:
                    raise UsageError(
                        f"{field} {value!r} does not apply with mass {self.mass!r}: H is v^T M v / 2 + V(q) and "
                        "inputs act on the momenta only (docs/linkages.md); leave it out",
                        param=(field, "mass"),
                    )
        return PHNNConfig(state_dim=state_dim, control_dim=control_dim, units=units, **chosen)


FORM_FIELDS = tuple(f.name for f in dataclasses.fields(ModelForm))
if {*FORM_FIELDS, *DATA_FIELDS} != {f.name for f in dataclasses.fields(PHNNConfig)}:  # a field added to one only
    raise TypeError("ModelForm's fields must be PHNNConfig's but DATA_FIELDS: add the new field to both")


def whole_number(field: str, value, least: int) -> int:
    """``value`` as an int, where it is a whole number >= ``least`` (a bool is not); else a
    usage error naming ``field`` (a flag's value: exit 2)."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < least:
        raise UsageError(f"{field} must be a whole number >= {least}, got {value!r}", param=field)
    return int(value)


def _check_pairs(config: PHNNConfig) -> None:
    """The (q, p) pairs a structure or a separable H needs: an even state dimension; a general J has none."""
    if config.structure == "general":
        _check_general(config)
    if config.structure in PAIRED_STRUCTURES and config.state_dim % 2:
        raise InvalidInputError(
            f"a {config.structure} J needs an even state dimension (q, p pairs), got {config.state_dim}; "
            "give J from a file with --structure-file, or learn it with --structure general"
        )
    if config.hamiltonian == "separable" and config.state_dim % 2:
        raise InvalidInputError(f"a separable H = V(q) + T(p) needs an even state dimension, got {config.state_dim}")


def _check_general(config: PHNNConfig) -> None:
    """A general structure learns J(x) itself and has no (q, p) pairs: refuse what needs them,
    and the networks whose H would not be bounded below (docs/general.md)."""
    for field, wrong, why in (
        ("velocities", config.velocities, "has no (q, v) pairs and no mass"),
        ("hamiltonian", config.hamiltonian == "separable", "has no (q, p) pairs to separate H into V(q) + T(p)"),
        ("activation", config.activation != "tanh", "keeps H bounded below with a tanh network only"),
        ("depth", config.depth < 1, "keeps H bounded below with a tanh hidden layer: give depth >= 1"),
    ):
        if wrong:
            raise UsageError(
                f"structure 'general' {why}; leave {field} out or train another structure",
                param=(field, "structure"),
            )


def _state_indices(value, n: int, field: str, forms: str, param: str | None = None) -> list[int]:
    """The sorted distinct 0-based state indices in ``value`` ('1,3'); ``forms`` says what may be given."""
    try:
        indices = sorted({int(i) for i in str(value).split(",")})
    except ValueError:
        raise UsageError(f"{field} must be {forms} like '1,3', got {value!r}", param=param) from None
    if not indices or indices[0] < 0 or indices[-1] >= n:
        raise UsageError(
            f"{field} indices must lie in 0..{n - 1} (the state dimension is {n}), got {value!r}", param=param
        )
    return indices


def _normalise_indices(value: str, n: int, field: str) -> str:
    """'' or sorted distinct state indices '0,2'."""
    if not str(value).strip():
        return ""
    return ",".join(map(str, _state_indices(value, n, field, "0-based state indices", param=field)))


def _normalise_input_map(config: PHNNConfig) -> str:
    """'' or the velocity coordinate of each input, in the inputs' order ('2,3'); 'identity'
    is the velocities in order, one input each."""
    text = str(config.input_map).strip()
    if not text:
        return ""
    if not config.velocities:
        raise UsageError(
            "input_map names the velocity each input drives: give velocities too (--velocities)",
            param=("input_map", "velocities"),
        )
    velocities = config.momenta
    if text == "identity":
        if config.control_dim != len(velocities):
            raise InvalidInputError(
                f"input_map identity drives each of the {len(velocities)} velocities by its own input, but the "
                f"data have {config.control_dim} input(s); give the velocity each input drives, like "
                f"{','.join(map(str, velocities[: max(config.control_dim, 1)]))}",
                param="input_map",
            )
        return ",".join(map(str, velocities))
    try:
        indices = [int(i) for i in text.split(",")]
    except ValueError:
        raise UsageError(
            f"input_map must be identity or the velocity coordinate each input drives, like '2,3', got {text!r}",
            param="input_map",
        ) from None
    if len(indices) != config.control_dim:
        raise InvalidInputError(
            f"input_map names {len(indices)} coordinate(s), but the data have {config.control_dim} input(s): "
            "give one velocity coordinate per input",
            param="input_map",
        )
    wrong = [i for i in indices if i not in velocities]
    if wrong:
        raise InvalidInputError(
            f"input_map coordinate {wrong[0]} is not a velocity; the velocities are {', '.join(map(str, velocities))}",
            param="input_map",
        )
    return ",".join(map(str, indices))


def _normalise_coordinates(value: str, config: PHNNConfig, field: str) -> str:
    """'all', 'momenta' or sorted distinct indices '0,3'; a list naming all (or the momenta) becomes that word."""
    text = str(value).strip()
    if text == "all":
        return text
    n, pairs = config.state_dim, config.structure in PAIRED_STRUCTURES
    if text == "momenta":
        if not pairs:
            given = "a general J" if config.structure == "general" else "a J from a file"
            raise UsageError(
                f"{field}='momenta' needs a canonical or interleaved J (which names the momenta); "
                f"with {given} give 'all' or state indices like '1,3'",
                param=(field, "structure" if config.structure == "general" else "structure_file"),
            )
        return text
    indices = _state_indices(value, n, field, "momenta, all or 0-based state indices", param=field)
    if len(indices) == n:
        return "all"
    if pairs and tuple(indices) == config.momenta:
        return "momenta"
    return ",".join(map(str, indices))

"""Theorem 1's error bound for a composite model, against its measured error."""

from __future__ import annotations

import dataclasses
import os

from ..bound import composite_error_bound, sample_states
from ..coupling import coupling_scale
from ..errors import InvalidInputError, UsageError
from ..io.hdf5 import read_trajectories
from ..io.models import load_models
from ..io.store import StorePath, open_store
from ..report import QUIET
from ..systems import Composite, system_from_description
from .common import check_data_matches, models_precision

NORMS = ("scaled", "euclidean")


@dataclasses.dataclass(frozen=True)
class BoundResult:
    hash: str
    values: dict  # eps, eta, gamma, sigma, bound, measured_error, ... (see phctl.bound.composite_error_bound)


def bound(  # noqa: PLR0913 - the model, the data and the sample's options
    ref: str,
    data: str | os.PathLike,
    *,
    max_points: int = 20_000,
    seed: int = 0,
    norm: str = "scaled",
    store: StorePath = None,
) -> BoundResult:
    """Evaluate Theorem 1 for composite ``ref`` on the states of ``data`` (which records its true system).

    Arguments:
        ref: a composite model.
        data: composite trajectories written by ``phctl simulate`` (attribute ``system``).
        max_points: use at most this many states, a uniform sample drawn with ``seed``.
        norm: "scaled" (each coordinate over its spread in the data,
            :func:`phctl.coupling.coupling_scale`: the same figures in any units) or
            "euclidean" (the state's own units, the paper's norms).
    """
    if max_points < 1:
        raise UsageError(f"max_points must be >= 1, got {max_points}", param="max_points")
    if norm not in NORMS:
        raise UsageError(f"norm must be one of {', '.join(NORMS)}, got {norm!r}", param="norm")
    st = open_store(store)
    digest = st.resolve(ref)
    with models_precision(False, st, [digest], QUIET, announce=False):  # float64 models load in float64
        (digest,), (model,) = load_models(st, [digest])
        if not isinstance(model, Composite):
            raise InvalidInputError(
                f"{ref} is a submodel, not a composite; Theorem 1 bounds a composition (see 'phctl compose')"
            )
        traj = read_trajectories(data)
        desc = traj.meta.get("system")
        if not isinstance(desc, dict):
            raise InvalidInputError(
                f"{data}: no true system recorded (attribute 'system'); the bound needs data written by 'phctl simulate'"
            )
        if traj.meta.get("velocities"):
            raise InvalidInputError(
                f"{data}: holds velocities (simulate --velocities), not the recorded system's momenta; "
                "Theorem 1 needs the system's own coordinates"
            )
        if desc.get("kind") == "phctl-model":
            raise InvalidInputError(f"{data}: holds a model's predictions, not simulated data of a true system")
        if desc.get("kind") != "composite":
            raise InvalidInputError(
                f"{data}: records a single {desc.get('kind')} system, not a composite; Theorem 1 needs composite data"
            )
        try:
            true = system_from_description(desc)
        except (KeyError, TypeError, ValueError) as e:
            raise InvalidInputError(f"{data}: the recorded system description is malformed ({e})") from None
        if not isinstance(true, Composite):
            raise InvalidInputError(f"{data}: the recorded system description is not a composite")
        check_data_matches(model, traj, data)
        if traj.state_dim != true.state_dim:
            raise InvalidInputError(
                f"{data}: states have dimension {traj.state_dim} but the recorded system's is {true.state_dim}"
            )
        valid = traj.transition_mask() if traj.ragged else None  # never the padding
        x, u = sample_states(traj.states, traj.controls_or_zeros(true.control_dim), max_points, seed, valid=valid)
        scale = coupling_scale(model.subsystems, traj.valid_states()) if norm == "scaled" else None
        values = composite_error_bound(true, model, x, u, scale=scale)
        values["norm"] = norm
        if scale is not None:
            values["scale"] = scale.tolist()
        return BoundResult(digest, values)

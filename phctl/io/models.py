"""Models as store objects.

An object is one JSON header line (compact, sorted keys) followed by a payload:

    {"format": "phctl-object", "format_version": 1, "kind": "phnn", "config": {...},
     "dtype": "float32", "provenance": {...}, "payload_bytes": N}\n<eqx.tree_serialise_leaves bytes>

    {"format": "phctl-object", "format_version": 1, "kind": "composite",
     "submodels": [hash, ...], "coupling": {"shape": [n, n], "upper": [[i, j, c_ij], ...]},
     "provenance": {...}}\n

    {"format": "phctl-object", "format_version": 3, "kind": "ensemble",
     "members": [hash, ...], "calibration": {"scales": [s_1, ..., s_n], ...}, "provenance": {...}}\n

Submodels and composites are written as format version 1 (as above), known parts
(``"kind": "known"``) as version 2, ensembles as version 3, and submodels with a full mass
(``--mass constant`` or ``configuration``) or a known input map as version 4, and submodels
with a learned J (``--structure general``) as version 5, and submodels with a Coulomb term in R
(``--friction coulomb``) as version 6; this phctl reads all six.
An ensemble lists its members (submodels or composites of one structure) by hash; its
optional calibration (phctl calibrate, or carried over from the parts by compose) holds a
factor per state coordinate on the half-width of the members' 90% band.

A composite names its submodels by hash, so one submodel used nine times in a
chain is stored once; C is kept sparse (its non-zero upper-triangle entries).

"dtype" (a PHNN's, and a composite's "state_coupling" term's) is the dtype of the
stored leaves: "float32", or "float64" for models trained with --x64. A missing
state-coupling dtype (objects written before it was recorded) means float32.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .. import __version__
from ..errors import InvalidInputError, StoreDamagedError, VersionError
from .store import Store

FORMAT = "phctl-object"
FORMAT_VERSION = 8  # the newest object version this phctl reads and writes
# Submodels and composites are still written as version 1 (their bytes, so their hashes, are as
# before); known parts are version 2, so that a phctl older than them says "upgrade" instead of
# taking the object for damage.
KNOWN_VERSION = 2
ENSEMBLE_VERSION = 3
# A PHNN with a full mass (PHNNConfig.mass constant or configuration) or a known input map: its
# config has fields, and its leaves a layout, that a phctl before them cannot build.
LINKAGE_VERSION = 4
# A PHNN with a learned J (PHNNConfig.structure general): a structure value and a network
# (structure_net) that a phctl before them cannot build.
GENERAL_VERSION = 5
# A PHNN with a Coulomb term in R (PHNNConfig.friction coulomb): a config field and a leaf
# (friction_param) that a phctl before them cannot build.
FRICTION_VERSION = 6
# A PHNN whose V has weights on the angles' harmonics (PHNNConfig.potential_harmonics): a config
# field and a leaf (potential_weight) that a phctl before them cannot build.
HARMONICS_VERSION = 7
# A PHNN whose M(q) network is one layer of features (PHNNConfig.mass_features): a config field
# that a phctl before it would not read, building the network like the others.
MASS_FEATURES_VERSION = 8


def _encode(header: dict, payload: bytes = b"", *, version: int = 1) -> bytes:
    header = {"format": FORMAT, "format_version": version, **header, "payload_bytes": len(payload)}
    return json.dumps(header, sort_keys=True, separators=(",", ":")).encode() + b"\n" + payload


def decode(data: bytes, digest: str = "?") -> tuple[dict, bytes]:
    head, sep, payload = data.partition(b"\n")
    try:
        header = json.loads(head)
        ok = sep and isinstance(header, dict) and header.get("format") == FORMAT
    except (ValueError, UnicodeDecodeError):
        ok = False
    if not ok:
        raise StoreDamagedError(f"object {digest[:12]} is not a phctl model object")
    if int(header.get("format_version", 0)) > FORMAT_VERSION:
        raise VersionError(
            f"object {digest[:12]} has format version {header['format_version']}, newer than this phctl "
            f"reads ({FORMAT_VERSION}); upgrade phctl"
        )
    if header.get("payload_bytes") != len(payload):
        raise StoreDamagedError(f"object {digest[:12]} is truncated")
    return header, payload


def encode_phnn(model, provenance: dict) -> bytes:
    import dataclasses

    import equinox as eqx

    from ..models import units_of

    buf = io.BytesIO()
    eqx.tree_serialise_leaves(buf, _without_units(model))  # the header's config holds them
    header = {
        "kind": "phnn",
        "config": dataclasses.replace(model.config, units=units_of(model)).to_json(),
        "dtype": str(model.J.dtype),
        "provenance": {"phctl_version": __version__, **provenance},
    }
    newer = model.config.mass != "diagonal" or bool(model.config.input_map)
    version = GENERAL_VERSION if model.config.structure == "general" else LINKAGE_VERSION if newer else 1
    if model.config.friction != "none":
        version = FRICTION_VERSION
    if model.config.potential_harmonics:
        version = HARMONICS_VERSION
    if model.config.mass_features:
        version = MASS_FEATURES_VERSION
    return _encode(header, buf.getvalue(), version=version)


def encode_known(part) -> bytes:
    """A part used by its kind's own equations (``known = true``): its kind and parameters, no payload.

    The same part gives the same bytes, so the same hash; composites reference it like a submodel.
    """
    return _encode({"kind": "known", "system": part.describe()}, version=KNOWN_VERSION)


def encode_composite(submodel_hashes: list[str], C, provenance: dict, state_coupling=None) -> bytes:
    """A composite: submodels by hash, the constant C sparsely, and any state-dependent
    term C_phi(x) (its architecture in the header, its leaves as the payload)."""
    from ..systems import coupling_to_json  # imports JAX: not at module level, for the store verbs

    header = {
        "kind": "composite",
        "submodels": list(submodel_hashes),
        "coupling": coupling_to_json(C),
        "provenance": {"phctl_version": __version__, **provenance},
    }
    payload = b""
    if state_coupling is not None:
        import equinox as eqx

        header["state_coupling"] = {
            "width": state_coupling.width,
            "depth": state_coupling.depth,
            "entries": [[a, b] for a, b in zip(state_coupling.upper_rows, state_coupling.upper_cols)],
            "dtype": str(state_coupling.net.layers[0].weight.dtype),
        }
        if state_coupling.units is not None:
            center, scale, time_energy = state_coupling.units
            header["state_coupling"]["units"] = {
                "center": list(center),
                "scale": list(scale),
                "time_energy": time_energy,
            }
        buf = io.BytesIO()
        eqx.tree_serialise_leaves(buf, state_coupling)
        payload = buf.getvalue()
    return _encode(header, payload)


def encode_ensemble(member_hashes: Sequence[str], provenance: dict, calibration: dict | None = None) -> bytes:
    """An ensemble: its members by hash, in member order, and an optional band calibration."""
    header: dict = {
        "kind": "ensemble",
        "members": list(member_hashes),
        "provenance": {"phctl_version": __version__, **provenance},
    }
    if calibration is not None:
        header["calibration"] = calibration
    return _encode(header, version=ENSEMBLE_VERSION)


def references(header: dict) -> list[str]:
    """The objects an object's header names: a composite's submodels, an ensemble's members."""
    return list(header.get("submodels", [])) + list(header.get("members", []))


def read_header(store: Store, digest: str) -> dict:
    return decode(store.get(digest), digest)[0]


@dataclasses.dataclass(frozen=True)
class ObjectHeader:
    """A store object's header, read once: its kind ("phnn", "known", "composite", "ensemble";
    None where the header has none), its format version, the objects it names (a composite's
    submodels, an ensemble's members) and the header itself (``raw``) for the rest."""

    kind: str | None
    format_version: int
    submodels: tuple[str, ...]
    members: tuple[str, ...]
    raw: dict

    @classmethod
    def of(cls, header: dict) -> ObjectHeader:
        kind = header.get("kind")
        return cls(
            None if kind is None else str(kind),
            int(header.get("format_version", 0)),
            tuple(header.get("submodels", [])),
            tuple(header.get("members", [])),
            header,
        )

    @property
    def references(self) -> list[str]:
        """As :func:`references`: the submodels, then the members."""
        return [*self.submodels, *self.members]

    @property
    def provenance(self) -> dict:
        return self.raw.get("provenance", {})

    @property
    def calibration(self) -> dict | None:
        """An ensemble's band calibration, if it has one."""
        return self.raw.get("calibration")


def object_header(store: Store, digest: str) -> ObjectHeader:
    """The header of object ``digest`` as an :class:`ObjectHeader`."""
    return ObjectHeader.of(read_header(store, digest))


def load_model(store: Store, digest: str, _cache: dict | None = None) -> Any:
    """Rebuild the model an object holds (a PHNN, a known part, a composite, or an ensemble as
    :class:`phctl.ensemble.Ensemble`), in its recorded dtype.

    A float64 object needs JAX in float64 (``with jax.enable_x64(True):``, as the
    commands arrange); with x64 off, JAX holds float32 only and its leaves are rounded
    to float32. A composite's constant C comes back in the default float dtype.
    """
    cache = {} if _cache is None else _cache
    if digest in cache:
        return cache[digest]
    header, payload = decode(store.get(digest), digest)
    if header.get("kind") == "phnn":
        model = _phnn_from(header, payload, digest)
    elif header.get("kind") == "known":
        from ..systems import system_from_description

        try:
            model = system_from_description(header["system"])
        except (KeyError, TypeError, ValueError, InvalidInputError) as e:
            raise StoreDamagedError(f"object {digest[:12]} holds no valid part ({e})") from None
    elif header.get("kind") == "ensemble":
        from ..ensemble import stack_members

        if any(store_kind(store, h) == "ensemble" for h in header["members"]):
            raise StoreDamagedError(f"object {digest[:12]} is an ensemble of ensembles, which phctl does not make")
        model = stack_members([load_model(store, h, cache) for h in header["members"]])
    elif header.get("kind") == "composite":
        from ..systems import SparseCoupling
        from ..systems import coupling_from_json as sparse_from_json
        from ..systems.composite import Composite

        subs = [load_model(store, h, cache) for h in header["submodels"]]
        sc = sparse_from_json(header["coupling"])
        term = _state_coupling_from(header, payload, digest) if "state_coupling" in header else None
        vals = np.asarray(sc.vals, _stored_dtype("float64"))  # JSON numbers: float64, or float32 without x64
        model = Composite(subs, SparseCoupling(sc.shape, sc.rows, sc.cols, vals), term)
    else:
        raise StoreDamagedError(f"object {digest[:12]} has unknown kind {header.get('kind')!r}")
    cache[digest] = model
    return model


def _stored_dtype(recorded: str):
    """The dtype leaves recorded as ``recorded`` load in: float64 needs JAX's x64 mode."""
    import jax

    if recorded not in ("float32", "float64"):
        raise ValueError(f"unknown dtype {recorded!r}")
    return np.dtype(np.float64 if recorded == "float64" and jax.config.read("jax_enable_x64") else np.float32)


def _deserialise(payload: bytes, build, recorded: str):
    """Leaves from ``payload`` into the module ``build()`` makes, in the recorded dtype.

    Only the shapes of ``build()`` are traced (``eqx.filter_eval_shape``): running its
    random initialisers would compile a kernel per weight shape, seconds per command.
    Equinox checks that every stored leaf matches its place.
    """
    import equinox as eqx
    import jax

    from .._runtime.host import to_device

    dtype = _stored_dtype(recorded)

    def in_dtype(leaf):
        if isinstance(leaf, jax.ShapeDtypeStruct) and jax.numpy.issubdtype(leaf.dtype, jax.numpy.floating):
            return jax.ShapeDtypeStruct(leaf.shape, dtype)
        return leaf

    skeleton = jax.tree_util.tree_map(in_dtype, eqx.filter_eval_shape(build))

    round_leaves = dtype.name != recorded  # float64 leaves without x64: round them to float32 explicitly

    def spec(f, like):
        # Equinox's default lifts each leaf with jnp.asarray (see to_device for why not).
        if isinstance(like, (jax.Array, jax.ShapeDtypeStruct)):
            leaf = np.load(f)
            return to_device(leaf.astype(dtype) if round_leaves else leaf)
        return eqx.default_deserialise_filter_spec(f, like)

    return eqx.tree_deserialise_leaves(io.BytesIO(payload), skeleton, filter_spec=spec)


def _state_coupling_from(header: dict, payload: bytes, digest: str):
    import jax

    from ..models import StateCoupling

    spec = header["state_coupling"]
    try:

        def build():
            return StateCoupling(
                header["coupling"]["shape"][0],
                spec["entries"],
                width=spec["width"],
                depth=spec["depth"],
                key=jax.random.PRNGKey(0),
                units=None
                if "units" not in spec
                else (spec["units"]["center"], spec["units"]["scale"], spec["units"]["time_energy"]),
            )

        return _deserialise(payload, build, spec.get("dtype", "float32"))
    except Exception as e:  # noqa: BLE001 - any decoding failure means a bad object
        raise StoreDamagedError(f"object {digest[:12]} has an undecodable state-dependent coupling ({e})") from None


def _without_units(model):
    """A PHNN without its units' arrays (they are stored as values, in the header's config)."""
    import equinox as eqx

    return model if model.units is None else eqx.tree_at(lambda m: m.units, model, None)


def _phnn_from(header: dict, payload: bytes, digest: str):
    import equinox as eqx
    import jax

    from ..models import LEGACY_CONFIG, PHNN, PHNNConfig, UnitArrays, Units

    try:
        config = PHNNConfig(**{**LEGACY_CONFIG, **header["config"]})
        J = np.zeros((config.state_dim, config.state_dim)) if config.structure == "custom" else None
        recorded = header.get("dtype", "float32")
        model = _deserialise(payload, lambda: _without_units(PHNN(config, J=J, key=jax.random.PRNGKey(0))), recorded)
        if not isinstance(config.units, Units):
            return model
        units = UnitArrays.of(config.units, _stored_dtype(recorded))
        return eqx.tree_at(lambda m: m.units, model, units, is_leaf=lambda x: x is None)
    except Exception as e:  # noqa: BLE001 - any decoding failure means a bad object
        raise StoreDamagedError(f"object {digest[:12]} cannot be decoded as a PHNN ({e})") from None


def store_kind(store: Store, digest: str) -> str:
    return str(object_header(store, digest).kind)


def submodel_hashes(store: Store, digest: str) -> list[str]:
    """The PHNN objects a model uses: itself, a composite's distinct submodels, an ensemble's members'."""
    header = read_header(store, digest)
    if header["kind"] == "composite":
        return list(dict.fromkeys(header["submodels"]))
    if header["kind"] == "ensemble":
        return list(dict.fromkeys(h for m in header["members"] for h in submodel_hashes(store, m)))
    return [digest]


def reachable(store: Store, roots: list[str] | None = None) -> set[str]:
    """Every object ``roots`` reach (default: every name's object), directly or through composites."""
    seen: set[str] = set()
    stack = list(store.refs().values() if roots is None else roots)
    while stack:
        d = stack.pop()
        if d in seen:
            continue
        try:
            present = store.has(d)
        except StoreDamagedError:  # a link in its place, or no hash: left alone (gc reports the links)
            seen.add(d)
            continue
        if not present:
            continue
        seen.add(d)
        try:
            header = read_header(store, d)
        except StoreDamagedError:
            continue  # keep a damaged object reachable: verify reports it, gc must not hide it
        stack.extend(references(header))
    return seen


@dataclasses.dataclass(frozen=True)
class Collected:
    """What ``collect_garbage`` deleted (or would), and the damage it left where it was."""

    deleted: list[str]  # object hashes
    links: list[Path]  # symbolic links in the store: never followed, never deleted


def collect_garbage(store: Store, *, dry_run: bool = False) -> Collected:
    """Delete unreachable objects and dead writers' temporary files, under the exclusive lock.

    Nothing is deleted through a link, nor is a link itself deleted: the links found are
    returned for the caller to report (``phctl store gc`` exits 5 on them).
    """
    if not store.root.is_dir():
        return Collected([], [])
    with store.lock(exclusive=True):
        links = store.links()
        keep = reachable(store)
        doomed = [d for d in store.list_objects() if d not in keep]
        if not dry_run:
            for d in doomed:
                store.remove(d)
            for tmp in store.temporaries():  # no writer holds the lock: these are dead
                with contextlib.suppress(FileNotFoundError):
                    store.unlink(tmp)
    return Collected(doomed, links)


def float64_objects(store: Store, hashes) -> list[str]:
    """The objects among ``hashes`` (a composite's submodels and state term included) stored in float64."""
    found, seen, todo = [], set(), list(dict.fromkeys(hashes))
    while todo:
        h = todo.pop(0)
        if h in seen:
            continue
        seen.add(h)
        header = read_header(store, h)
        if header.get("kind") in ("composite", "ensemble"):
            if header.get("state_coupling", {}).get("dtype") == "float64":
                found.append(h)
            todo.extend(dict.fromkeys(references(header)))
        elif header.get("dtype") == "float64":
            found.append(h)
    return found


def load_models(store: Store, refs: list[str]) -> tuple[list[str], list]:
    """Resolve refs and load them; returns (hashes, models), a model used twice loaded once.

    Under float64 (``jax.enable_x64``) every model comes back in float64: float32 ones
    are cast up, exactly, so that mixed submodels compute in one dtype.
    """
    import jax

    cache: dict = {}
    hashes = [store.resolve(r) for r in refs]
    models = [load_model(store, h, cache) for h in hashes]
    if jax.config.read("jax_enable_x64"):
        from ..simulation import to_float64

        wide = {id(m): to_float64(m) for m in models}
        models = [wide[id(m)] for m in models]
    return hashes, models


def store_composite(
    store: Store,
    hashes: list[str],
    C,
    provenance: dict,
    name: str | None,
    state_coupling=None,
    objects: Sequence[bytes] = (),
) -> str:
    """Write a composite object (and name it) under the store's writer lock; returns its hash.

    ``objects`` (the composite's known parts) are written first, under the same lock. Under
    the lock gc cannot run, so checking that the submodels are still there makes sure the
    composite never references a deleted object.
    """
    with store.lock():
        for blob in objects:
            store.put(blob)
        gone = [h for h in dict.fromkeys(hashes) if not store.path_of(h).exists()]
        if gone:
            raise StoreDamagedError(f"submodel {gone[0][:12]} was removed while this command ran (by gc?); rerun it")
        digest = store.put(encode_composite(hashes, C, provenance, state_coupling))
        if name:
            store.set_ref(name, digest)
    return digest


def store_composite_ensemble(
    store: Store,
    members: Sequence[Sequence[str]],
    couplings: Sequence,
    provenance: dict,
    name: str | None,
    *,
    ensemble: dict | None = None,
    own: Sequence[dict] | None = None,
    objects: Sequence[bytes] = (),
) -> tuple[str, list[str]]:
    """Write an ensemble of composites (member i: submodels ``members[i]`` through
    ``couplings[i]``, its provenance ``provenance`` and ``own[i]``), and the ensemble object
    listing them, under one writer lock. ``ensemble`` may give the ensemble's ``calibration``
    and its ``part_ensembles`` (per subsystem, the ensemble its models come from, or None),
    which its provenance records.

    Returns (the ensemble's hash, the composites' hashes). As :func:`store_composite`,
    the submodels are checked to be there under the lock.
    """
    import hashlib

    extra = own if own is not None else [{}] * len(members)
    blobs = [
        encode_composite(list(h), C, {**provenance, **e}) for h, C, e in zip(members, couplings, extra, strict=True)
    ]
    digests = [hashlib.sha256(b).hexdigest() for b in blobs]
    extras = ensemble or {}
    recorded = {
        "composed": provenance,
        **({"part_ensembles": extras["part_ensembles"]} if "part_ensembles" in extras else {}),
    }
    listing = encode_ensemble(digests, recorded, extras.get("calibration"))
    with store.lock():
        for blob in objects:
            store.put(blob)
        gone = [h for h in dict.fromkeys(h for m in members for h in m) if not store.path_of(h).exists()]
        if gone:
            raise StoreDamagedError(f"submodel {gone[0][:12]} was removed while this command ran (by gc?); rerun it")
        for blob in blobs:
            store.put(blob)
        digest = store.put(listing)
        if name:
            store.set_ref(name, digest)
    return digest, digests


def put_named(store: Store, blobs: list[bytes], names: Sequence[str | None]) -> list[str]:
    """Write objects and their names (None: unnamed) under one writer lock; returns their hashes."""
    with store.lock():
        out = []
        for blob, name in zip(blobs, names, strict=True):
            digest = store.put(blob)
            if name:
                store.set_ref(name, digest)
            out.append(digest)
    return out

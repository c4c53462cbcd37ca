"""Training checkpoints in the store: ``<store>/checkpoints/<key>``.

The key is a sha256 of everything that determines the result (the data's content
hash, the architecture, the training options), so ``--resume`` finds the
checkpoint of exactly this run and can never continue a different one. A
checkpoint is a JSON header line (step, history) followed by the serialised
leaves of (trainable parameters, optimiser state); it is written atomically and
deleted once the finished model is stored.
"""

from __future__ import annotations

import io
import json

from .. import __version__
from .._runtime.digest import content_hash
from .atomic import write_bytes_atomic
from .store import Store

FORMAT = "phctl-checkpoint"
FORMAT_VERSION = 1


def checkpoint_key(**determinants) -> str:
    blob = json.dumps(determinants, sort_keys=True, separators=(",", ":"), default=str)
    return content_hash(blob.encode())


def _path(store: Store, key: str):
    return store.inside(store.root / "checkpoints" / key)  # never through a link


def save_checkpoint(store: Store, key: str, state) -> None:
    import equinox as eqx

    path = _path(store, key)
    buf = io.BytesIO()
    leaves = (state.params, state.opt_state) if state.best is None else (state.params, state.opt_state, state.best)
    eqx.tree_serialise_leaves(buf, leaves)
    header = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "key": key,
        "step": state.step,
        "history": state.history,
        "pending_losses": state.pending_losses,
        "phctl_version": __version__,
    }
    if state.selection is not None:  # validation: each member's best so far (its params follow the state's)
        header["selection"] = [record.to_json() for record in state.selection]
    path.parent.mkdir(parents=True, exist_ok=True)
    write_bytes_atomic(_path(store, key), json.dumps(header, sort_keys=True).encode() + b"\n" + buf.getvalue())


def load_checkpoint(store: Store, key: str, like):
    """The saved TrainState of this run, or None if there is none (or it cannot be used)."""
    import equinox as eqx

    from ..training import Selection, TrainState

    path = _path(store, key)
    if not path.is_file():
        return None
    try:
        head, _, payload = path.read_bytes().partition(b"\n")
        header = json.loads(head)
        if header.get("format") != FORMAT or header.get("key") != key:
            return None
        selection = header.get("selection")
        like_leaves = (like.params, like.opt_state) if selection is None else (like.params, like.opt_state, like.params)
        leaves = eqx.tree_deserialise_leaves(io.BytesIO(payload), like_leaves)
    except Exception:  # noqa: BLE001 - an unusable checkpoint means starting over, not failing
        return None
    params, opt_state, best = leaves if selection is not None else (*leaves, None)
    records = None if selection is None else [Selection.from_json(record) for record in selection]
    return TrainState(
        params, opt_state, int(header["step"]), header["history"], header["pending_losses"], best, records
    )


def remove_checkpoint(store: Store, key: str) -> None:
    if _path(store, key).exists():
        store.unlink(_path(store, key))

"""The content hash: what names a stored object, a dataset, a checkpoint and a given coupling."""

from __future__ import annotations

import hashlib


def content_hash(*parts: bytes) -> str:
    """The sha256 of ``parts`` one after the other (the bytes of one object, or its pieces in
    order), as 64 lowercase hex digits: the one content hash of phctl."""
    h = hashlib.sha256()
    for part in parts:
        h.update(part)
    return h.hexdigest()

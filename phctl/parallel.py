"""Device meshes for data-parallel work, on JAX's own distribution (``jax.sharding``).

One mesh axis, ``"devices"``: training shards the minibatch (one model) or the
ensemble members (``--seeds``) along it, and rollouts shard their trajectories.
On a CPU, ``XLA_FLAGS=--xla_force_host_platform_device_count=N`` makes N devices
of one host; across hosts, call ``jax.distributed.initialize()`` first (see the
README), after which ``jax.devices()`` lists every host's devices.
"""

from __future__ import annotations

import os

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from .errors import InvalidInputError

AXIS = "devices"


def device_mesh(count: int | str | None) -> Mesh | None:
    """A one-axis mesh of the first ``count`` devices ("all": every device); None for one device."""
    available = jax.devices()
    if count is None:
        return None
    if count == "all":
        n = len(available)
    else:
        try:
            n = int(count)
        except ValueError:
            raise InvalidInputError(f"--devices takes a number or 'all', got {count!r}") from None
        if n < 1:
            raise InvalidInputError(f"--devices must be >= 1, got {n}")
        if n > len(available):
            hint = (" (on a CPU, set XLA_FLAGS=--xla_force_host_platform_device_count=N to split it into N devices)"
                    if available[0].platform == "cpu" else "")
            raise InvalidInputError(f"--devices {n}: only {len(available)} device(s) are visible{hint}")
    return None if n == 1 else Mesh(np.array(available[:n]), (AXIS,))


def replicated(mesh: Mesh, tree):
    """``tree``'s arrays copied to every device of ``mesh`` (other leaves stay as they are)."""
    sharding = NamedSharding(mesh, PartitionSpec())
    return jax.tree_util.tree_map(lambda a: jax.device_put(a, sharding) if isinstance(a, jax.Array) else a, tree)


def split_leading(mesh: Mesh) -> NamedSharding:
    """Arrays split along their leading axis across ``mesh``."""
    return NamedSharding(mesh, PartitionSpec(AXIS))


def padded_count(n: int, mesh: Mesh | None) -> int:
    """The smallest multiple of the mesh size that holds ``n`` items."""
    size = 1 if mesh is None else mesh.size
    return -(-n // size) * size


def request_devices(count: int | str | None) -> None:
    """Ask for ``count`` CPU devices ("all": one per core) before JAX starts its backends.

    A CPU is one device unless split; this splits it so that ``--devices`` works on
    a CPU-only host without XLA_FLAGS. GPUs and TPUs are unaffected. Once any JAX
    computation has run the split can no longer change (``device_mesh`` then says
    how many devices there are).
    """
    if count is None or count in (1, "1"):
        return
    try:
        n = len(os.sched_getaffinity(0)) if count == "all" else int(count)
    except (ValueError, AttributeError):
        return  # device_mesh reports a bad count
    if n > 1:
        try:
            jax.config.update("jax_num_cpu_devices", n)
        except RuntimeError:
            pass  # backends already started (an in-process caller)

"""Device meshes for data-parallel work, on JAX's own distribution (``jax.sharding``).

One mesh axis, ``"devices"``: training shards the minibatch (one model) or the
ensemble members (``--seeds``) along it, and rollouts shard their trajectories.
On a CPU, ``request_devices`` (``jax_num_cpu_devices``) or
``XLA_FLAGS=--xla_force_host_platform_device_count=N`` makes N devices of one host; across hosts, call ``jax.distributed.initialize()`` first (see the
README), after which ``jax.devices()`` lists every host's devices.
"""

from __future__ import annotations

import functools
import os
from typing import Any

import jax
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from ..errors import InvalidInputError, UsageError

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
            raise UsageError(f"devices takes a number or 'all', got {count!r}", param="devices") from None
        if n < 1:
            raise UsageError(f"devices must be >= 1, got {n}", param="devices")
        if n > len(available):
            hint = (
                " (phctl splits a CPU into --devices N itself; from Python, call "
                "jax.config.update('jax_num_cpu_devices', N) before any JAX computation)"
                if available[0].platform == "cpu"
                else ""
            )
            raise UsageError(f"devices {n}: only {len(available)} device(s) are visible{hint}", param="devices")
    return None if n == 1 else Mesh(np.array(available[:n]), (AXIS,))


def replicated(mesh: Mesh, tree):
    """``tree``'s arrays copied to every device of ``mesh`` (other leaves stay as they are)."""
    sharding = NamedSharding(mesh, PartitionSpec())
    return jax.tree_util.tree_map(lambda a: jax.device_put(a, sharding) if isinstance(a, jax.Array) else a, tree)


def gathered(mesh: Mesh | None, tree):
    """``tree`` with every array whole on every device, so that each process can read it
    (in a multi-process run a sharded array has parts on other hosts)."""
    if mesh is None or jax.process_count() == 1:  # every part is on this host, where np.asarray reads it whole
        return tree
    return _gather(mesh)(tree)


@functools.cache
def _gather(mesh: Mesh):
    # One jitted identity per mesh: a fresh jax.jit per call would trace and compile
    # again after every training block.
    return jax.jit(lambda t: t, out_shardings=NamedSharding(mesh, PartitionSpec()))


def split_leading(mesh: Mesh) -> NamedSharding:
    """Arrays split along their leading axis across ``mesh``."""
    return NamedSharding(mesh, PartitionSpec(AXIS))


def padded_count(n: int, mesh: Mesh | None) -> int:
    """The smallest multiple of the mesh size that holds ``n`` items."""
    size = 1 if mesh is None else mesh.size
    return -(-n // size) * size


def core_count() -> int:
    """The CPU cores this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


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
        n = core_count() if count == "all" else int(count)
    except ValueError:
        return  # device_mesh reports a bad count
    if n > 1:
        try:
            jax.config.update("jax_num_cpu_devices", n)
        except RuntimeError:
            pass  # backends already started (an in-process caller)


ONE_THREAD_MAX_ROWS = 1024  # crossover measured by benchmarks/cpu_threads.py


def request_one_thread_for_small_steps(rows_per_step: int) -> None:
    """Run XLA's CPU work on one thread when every training step is small.

    At batch 32 a step is a few hundred kernels of microseconds each, and XLA's CPU
    thread pool spends more handing them between cores than it gains: one thread
    trains faster up to about a thousand rows per step, and slower above
    (benchmarks/cpu_threads.py). The bits are the same either way. Only the CPU
    client reads the setting (PJRT_NPROC, when JAX starts its backends), so GPUs are
    unaffected, and a PJRT_NPROC or NPROC of the user's own wins. Call it after
    ``request_devices`` and only for one-device work; once the backends run (an
    in-process caller) it changes nothing.
    """
    if "PJRT_NPROC" in os.environ or "NPROC" in os.environ or rows_per_step > ONE_THREAD_MAX_ROWS:
        return
    os.environ["PJRT_NPROC"] = "1"
    try:
        jax.devices()  # the CPU client sizes its thread pool now
    finally:
        del os.environ["PJRT_NPROC"]  # not passed on to processes phctl starts


def start_distributed() -> None:
    """Join a multi-process run: one phctl process per host, all started alike.

    ``jax.distributed.initialize`` finds the coordinator, the process count and this
    process's rank itself under SLURM, Open MPI and other launchers it knows; elsewhere
    set JAX_COORDINATOR_ADDRESS (host:port of process 0), JAX_NUM_PROCESSES and
    JAX_PROCESS_ID. Afterwards ``jax.devices()`` lists every process's devices.
    """
    kwargs: dict[str, Any] = {}
    if "JAX_NUM_PROCESSES" in os.environ or "JAX_PROCESS_ID" in os.environ:
        try:
            kwargs = {
                "num_processes": int(os.environ["JAX_NUM_PROCESSES"]),
                "process_id": int(os.environ["JAX_PROCESS_ID"]),
            }
        except (KeyError, ValueError):
            raise InvalidInputError(
                "distributed: set both JAX_NUM_PROCESSES and JAX_PROCESS_ID to integers", param="distributed"
            ) from None
    try:
        jax.config.update("jax_cpu_collectives_implementation", "gloo")  # CPU hosts talk over TCP
        jax.distributed.initialize(**kwargs)
    except (RuntimeError, ValueError) as e:
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise InvalidInputError(
            f"distributed could not join a multi-process run: {first}", param="distributed"
        ) from None


def is_writer() -> bool:
    """Whether this process writes results: the only one, or process 0 of a multi-process run."""
    return jax.process_index() == 0

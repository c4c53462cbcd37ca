"""Wall-clock timing shared by the benchmark scripts.

Scripts run as ``python benchmarks/NAME.py`` have this directory on ``sys.path``, so
they import it as ``from timing import best_of, process_seconds``.

- ``best_of`` times a function in this process and waits for JAX's asynchronous
  results before it stops the clock.
- ``process_seconds`` times a command in fresh processes, as a user runs it, with
  the persistent compilation cache off unless asked for (see ``process_env``).

Neither imports jax: a script that times only processes stays free of it.
``phctl_stdout`` runs a phctl command line in this process (it imports phctl when called).
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

PHCTL = [sys.executable, "-m", "phctl"]
"""The command line of phctl, run by this interpreter (prefix it to phctl's arguments)."""


def best_of(fn: Callable[[], Any], repeats: int = 3, *, warmup: int = 0) -> tuple[float, Any]:
    """(fastest wall time of ``repeats`` calls of ``fn()`` in seconds, the last call's result).

    ``warmup`` untimed calls run first (to compile). Each timed call includes waiting for
    the JAX arrays in its result (``jax.block_until_ready`` on the returned pytree);
    results without JAX arrays are returned as they are. Only pytree leaves are waited
    for: an object JAX does not traverse (a plain dataclass such as phctl's FitResult)
    is one opaque leaf, so return the arrays inside it (``train(...).model``).
    """
    if repeats < 1:
        raise ValueError(f"repeats must be at least 1, not {repeats}")
    result = None
    for _ in range(warmup):
        result = _ready(fn())
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        result = _ready(fn())
        best = min(best, time.perf_counter() - start)
    return best, result


def _ready(result: Any) -> Any:
    # A result can hold JAX arrays only once jax is imported, so a process without jax
    # never imports it here (and no import lands inside a timed call).
    jax = sys.modules.get("jax")
    return result if jax is None else jax.block_until_ready(result)


def process_env(env: Mapping[str, str | None] | None = None, *, cache: bool = False) -> dict[str, str]:
    """The environment of a child process: this one's, updated by ``env`` (None removes a variable).

    Unless ``cache`` is true, or ``env`` names its own ``PHCTL_COMPILATION_CACHE``, the
    child gets ``PHCTL_COMPILATION_CACHE=off``, so that a timing never measures a warm
    persistent compilation cache by accident (phctl keeps compiled programs in
    ``~/.cache/phctl/jax`` by default). Unless ``cache`` is true, an inherited
    ``JAX_COMPILATION_CACHE_DIR`` (which would win over phctl's setting, and turns JAX's
    cache on in any process) is dropped as well, unless ``env`` sets it.
    """
    env = dict(env or {})
    child = dict(os.environ)
    if not cache:
        env.setdefault("PHCTL_COMPILATION_CACHE", "off")
        env.setdefault("JAX_COMPILATION_CACHE_DIR", None)
    for name, value in env.items():
        if value is None:
            child.pop(name, None)
        else:
            child[name] = value
    return child


def process_seconds(
    argv: Sequence[object] | Callable[[str], Sequence[object]],
    *,
    env: Mapping[str, str | None] | None = None,
    repeats: int = 1,
    cache: bool = False,
    returncode: int | None = 0,
) -> float:
    """Fastest wall time in seconds of ``repeats`` runs of a command, each a fresh process.

    ``argv`` is the command (e.g. ``[*PHCTL, "train", ...]``; items are made str), or a
    function that takes a fresh empty temporary directory (a new one for each run, made
    and removed outside the timed span) and returns the command: a store each run starts
    from.
    ``env`` and ``cache`` are as in ``process_env``: by default the compilation cache is
    off. A run that does not exit with ``returncode`` (None accepts any) raises
    RuntimeError with its stderr. Output is captured and dropped.
    """
    if repeats < 1:
        raise ValueError(f"repeats must be at least 1, not {repeats}")
    child = process_env(env, cache=cache)
    best = float("inf")
    for _ in range(repeats):
        with tempfile.TemporaryDirectory() as work:
            command = [str(a) for a in (argv(work) if callable(argv) else argv)]
            start = time.perf_counter()
            done = subprocess.run(command, capture_output=True, env=child)
            elapsed = time.perf_counter() - start
        if returncode is not None and done.returncode != returncode:
            stderr = done.stderr.decode(errors="replace").strip()
            raise RuntimeError(f"{' '.join(command)} exited with {done.returncode} (expected {returncode}):\n{stderr}")
        best = min(best, elapsed)
    return best


def phctl_stdout(*argv: str) -> str:
    """``phctl ARGV`` in this process (its programs compiled once for every call of a
    benchmark): its standard output; a nonzero exit raises."""
    import contextlib
    import io

    from phctl.cli.app import main

    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        try:
            main(list(argv))
        except SystemExit as exit:
            if exit.code:
                raise
    return out.getvalue()

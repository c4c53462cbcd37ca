"""Programs whose compiled executables phctl keeps itself, found again without tracing.

JAX's persistent cache (``cli/app.py``'s ``use_compilation_cache``) is keyed by the lowered
program, so a warm process still traces and lowers every program before it finds it: for the
linear start's residuals and Jacobian (:func:`phctl.training.linear_start`), with their
forward-mode Jacobian of 16-step RK4 rollouts, that is most of a second of a warm ``train``
(benchmarks/README.md, "A second recording in other units"). A :func:`stored` program is
keyed before it is traced instead: by what determines its lowered program (phctl's source,
the versions of the libraries that trace it, JAX's configuration, the backend, the static
arguments and the arrays' shapes and dtypes). Its executable is kept beside JAX's cache
(``<cache>/phctl-programs``) and loaded from there in a later process, with no trace.

It changes no result: the program is the one the call traces (a ``jax.jit`` of the function
of the arguments' arrays, with everything else as constants, as ``eqx.filter_jit`` compiles it),
traced, compiled and written once; a later process runs those very bytes. Where the cache is
off, or an argument cannot be keyed (an object with no stable description, such as a
function defined inside another, or an array in a static field), the same program is traced
and compiled in the process as before, and nothing is kept.
"""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import hashlib
import json
import os
import sys
import tempfile
import threading
import weakref
from collections import OrderedDict
from collections.abc import Callable
from typing import Any, TypeVar, cast, overload

import equinox as eqx
import jax
import numpy as np

SUBDIRECTORY = "phctl-programs"
FORMAT = 1  # of the files: a JSON header line, then the serialised executable
# Programs one StoredProgram keeps in memory, the least recently used let go first: each loaded
# executable holds memory mappings of its own, and a process that compiles thousands of programs
# (a test worker) must not reach the kernel's limit on them (``vm.max_map_count``).
KEPT = 8
_instances: weakref.WeakSet[StoredProgram] = weakref.WeakSet()
_LEAF = object()  # an output array, where an output's structure is read


@functools.cache
def _source_digest() -> str:
    """phctl's source and the versions of what traces a program: any of them can change it."""
    import equinox
    import jaxlib.version
    import optax

    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    h = hashlib.sha256()
    for top, dirs, files in os.walk(root):
        dirs.sort()
        for name in sorted(files):
            if name.endswith(".py"):
                path = os.path.join(top, name)
                h.update(os.path.relpath(path, root).encode() + b"\0")
                with open(path, "rb") as f:
                    h.update(f.read() + b"\0")
    versions = (sys.version, jax.__version__, jaxlib.version.__version__, equinox.__version__, optax.__version__)
    h.update(repr((versions, np.__version__)).encode())
    return h.hexdigest()


# JAX's settings of its caches and its logs, which change no program (all others are in the key).
_NOT_PROGRAM = (
    "jax_compilation_cache",
    "jax_persistent_cache",
    "jax_enable_compilation_cache",
    "jax_raise_persistent_cache_errors",
    "jax_log_compiles",
    "jax_explain_cache_misses",
    "jax_logging_level",
    "jax_debug_log_modules",
)
# The modules whose functions a key may name: phctl's (its source is in the key) and those of
# the libraries whose versions are (a function of any other module could change unseen).
_KNOWN_MODULES = ("phctl", "jax", "jaxlib", "equinox", "optax", "numpy")
# What marks a repr that may not tell two values apart: an array's (rounded or abbreviated), and
# an object's address (which holds in this process only).
_ROUNDED = ("...", "rray(")
_ADDRESS = " at 0x"


def _environment() -> str:
    """JAX's configuration (x64 as this thread sees it), XLA's flags and the backend's devices."""
    devices = jax.devices()
    first = devices[0]
    return repr(
        (
            sorted((k, repr(v)) for k, v in jax.config.values.items() if not k.startswith(_NOT_PROGRAM)),
            bool(jax.config.read("jax_enable_x64")),
            os.environ.get("XLA_FLAGS", ""),
            first.platform,
            first.device_kind,
            first.client.platform_version,
            len(devices),
        )
    )


def _describe_leaf(leaf, keep: list) -> tuple[str, bool]:
    """(a description of one leaf of the arguments, whether it holds in another process)."""
    if eqx.is_array(leaf):  # what the trace sees of it (a NumPy array and a JAX array alike)
        weak = isinstance(leaf, jax.Array) and jax.typeof(leaf).weak_type
        text = f"array {np.shape(leaf)} {leaf.dtype} weak={weak}"
        if isinstance(leaf, jax.Array) and not isinstance(leaf.sharding, jax.sharding.SingleDeviceSharding):
            text += f" {leaf.sharding}"
        return text, True
    if leaf is None or isinstance(leaf, (bool, int, float, complex, str, bytes)):
        return f"{type(leaf).__name__} {leaf!r}", True
    if _frozen_record(leaf):  # a settings record of phctl's (a model's config): its fields say it all
        text = repr(leaf)
        if not any(mark in text for mark in (*_ROUNDED, _ADDRESS)):
            return f"record {type(leaf).__module__}.{type(leaf).__qualname__} {text}", True
    inner = getattr(leaf, "__wrapped__", leaf)  # a jitted function: the function it wraps
    module, name = getattr(inner, "__module__", None), getattr(inner, "__qualname__", None)
    code = getattr(inner, "__code__", None)
    known = bool(module) and module.split(".")[0] in _KNOWN_MODULES
    if known and name and code is not None and "<locals>" not in name and not getattr(inner, "__closure__", 1):
        # A function of a module's top level (a lambda there too: its line tells it apart),
        # which the module's source (phctl's digest, a library's version) fixes.
        return f"function {type(leaf).__name__} {module}.{name}:{code.co_firstlineno}", True
    keep.append(leaf)  # this process only: by identity, kept alive so that no other object takes its id
    return f"object {type(leaf).__name__} {id(leaf)}", False


def _frozen_record(leaf) -> bool:
    """A frozen dataclass of phctl's whose repr shows every field (so that it tells them apart)."""
    kind = type(leaf)
    params = getattr(kind, "__dataclass_params__", None)
    return (
        params is not None
        and params.frozen
        and kind.__module__.split(".")[0] == "phctl"
        and all(f.repr for f in dataclasses.fields(leaf))
    )


def _key(fn: Callable, args, kwargs, keep: list) -> tuple[str | None, bool]:
    """(the program's key, whether it holds in another process); None: no key (compile each call)."""
    leaves, treedef = jax.tree_util.tree_flatten((args, kwargs))
    described = [_describe_leaf(leaf, keep) for leaf in leaves]
    text = "\n".join([str(treedef), *(d for d, _ in described)])
    if any(mark in text for mark in _ROUNDED):  # an array in a static field
        return None, False
    stable = all(s for _, s in described) and _ADDRESS not in text
    parts = [_source_digest(), fn.__module__, fn.__qualname__, _environment(), text]
    return hashlib.sha256("\n".join(parts).encode()).hexdigest(), stable


def _skeleton(tree, count: list) -> Any:
    """``tree``'s structure as JSON: a leaf "*", None null, a tuple a list; None for anything else."""
    if tree is None:
        return None
    if type(tree) is tuple:
        parts = [_skeleton(t, count) for t in tree]
        return None if any(p is None and t is not None for p, t in zip(parts, tree)) else parts
    if tree is _LEAF:
        count[0] += 1
        return "*"
    return None


def _rebuild(skeleton, leaves) -> Any:
    if skeleton is None:
        return None
    if skeleton == "*":
        return next(leaves)
    return tuple(_rebuild(s, leaves) for s in skeleton)


_counts = threading.local()


def _count_hit(event: str, **_) -> None:
    if event == "/jax/compilation_cache/cache_hits":
        _counts.hits = getattr(_counts, "hits", 0) + 1


@functools.cache
def _listening() -> bool:
    jax.monitoring.register_event_listener(_count_hit)
    return True


def _cache_hits() -> int:
    """How many programs this thread has found in JAX's persistent cache (counted from the first call)."""
    _listening()
    return getattr(_counts, "hits", 0)


class _Program:
    """One program: its executable, and its outputs' structure (a JSON skeleton, or a treedef)."""

    def __init__(self, call: Callable, skeleton: Any = None, treedef=None) -> None:
        self.call, self.skeleton, self.treedef = call, skeleton, treedef

    def __call__(self, leaves: list):
        outputs = self.call(*leaves)
        if self.treedef is not None:
            return jax.tree_util.tree_unflatten(self.treedef, outputs)
        return _rebuild(self.skeleton, iter(outputs))


def _directory() -> str | None:
    chosen = getattr(jax.config, "jax_compilation_cache_dir", None) or os.environ.get("JAX_COMPILATION_CACHE_DIR")
    return None if not chosen else os.path.join(chosen, SUBDIRECTORY)


def _load(path: str, leaves: list, hinted) -> _Program | None:
    from jax.experimental import serialize_executable

    try:
        with open(path, "rb") as f:
            header = json.loads(f.readline())
            payload = f.read()
        if header.get("format") != FORMAT or header.get("inputs") != len(leaves):
            return None
        in_tree = jax.tree_util.tree_structure((tuple(leaves), {}))
        out_tree = jax.tree_util.tree_structure(tuple(range(header["outputs"])))
        loaded = serialize_executable.deserialize_and_load(payload, in_tree, out_tree)
    except Exception:  # noqa: BLE001 - a damaged or foreign file: compile instead, and let it go
        with contextlib.suppress(OSError):
            os.unlink(path)
        return None
    if header["skeleton"] == "outputs":  # the structure the program's ``outputs`` gives
        if hinted is None or hinted.num_leaves != header["outputs"]:
            return None
        return _Program(loaded, treedef=hinted)
    return _Program(loaded, header["skeleton"])


def _save(path: str, compiled, leaves: list, skeleton, outputs: int, name: str) -> None:
    from jax.experimental import serialize_executable

    try:
        payload, _, _ = serialize_executable.serialize(compiled)
        header = {"format": FORMAT, "program": name, "inputs": len(leaves), "outputs": outputs, "skeleton": skeleton}
        os.makedirs(os.path.dirname(path), exist_ok=True)
        fd, temporary = tempfile.mkstemp(dir=os.path.dirname(path), prefix=".tmp-")
        try:
            with os.fdopen(fd, "wb") as f:
                f.write(json.dumps(header).encode() + b"\n" + payload)
            os.replace(temporary, path)
        except BaseException:
            os.unlink(temporary)
            raise
    except Exception:  # noqa: BLE001 - an unwritable cache: the program ran; it is only not kept
        return


class StoredProgram:
    """A function compiled as ``eqx.filter_jit`` compiles it (its arguments' arrays traced, the
    rest constants of the program), whose executable is kept between processes (see the module's
    docstring) where its outputs are arrays, None and tuples of them."""

    def __init__(self, fn: Callable, outputs: Callable | None = None) -> None:
        functools.update_wrapper(self, fn)
        self._fn, self._outputs = fn, outputs
        self._programs: OrderedDict[str, tuple[_Program, list]] = OrderedDict()
        self._lock = threading.Lock()
        _instances.add(self)

    def _flat(self, static, treedef, out: dict, suffix: str = ""):
        fn = self._fn

        def program(*leaves):
            args, kwargs = eqx.combine(jax.tree_util.tree_unflatten(treedef, leaves), static)
            outputs, out["treedef"] = jax.tree_util.tree_flatten(fn(*args, **kwargs))
            return tuple(outputs)

        # Its name in JAX's compile log. A kept program's carries its key, which makes its entry in
        # JAX's cache its own: found there, an executable serialises without its code, so a
        # program is kept only when XLA compiled it (a new key: a new entry in JAX's cache too).
        program.__name__, program.__qualname__ = fn.__name__ + suffix, fn.__qualname__ + suffix
        return program

    def prepare(self, *args, **kwargs) -> Callable[[], Any]:
        """The program for these arguments, loaded or compiled now (before its first call, on any
        thread); returns a function of no arguments that runs it on them."""
        dynamic, static = eqx.partition((args, kwargs), eqx.is_array)
        leaves, treedef = jax.tree_util.tree_flatten(dynamic)
        keep: list = []
        key, stable = _key(self._fn, args, kwargs, keep)
        known = None
        if key is not None:
            with self._lock:
                known = self._programs.get(key)
                if known is not None:
                    self._programs.move_to_end(key)
        if known is not None:
            return functools.partial(known[0], leaves)
        directory = _directory() if stable else None
        path = None if directory is None else os.path.join(directory, key or "")
        hinted = None if self._outputs is None else self._outputs(*args, **kwargs)
        program = None if path is None or not os.path.exists(path) else _load(path, leaves, hinted)
        if program is None:
            out: dict = {}
            hits = _cache_hits()
            suffix = "" if path is None or key is None else f"__{key[:12]}"
            compiled = jax.jit(self._flat(static, treedef, out, suffix)).lower(*leaves).compile()
            if _cache_hits() != hits:  # from JAX's cache (a damaged file of ours): it would not serialise
                path = None
            program = _Program(compiled, treedef=out["treedef"])
            count = [0]
            leaves_out = [_LEAF] * out["treedef"].num_leaves
            skeleton = _skeleton(jax.tree_util.tree_unflatten(out["treedef"], leaves_out), count)
            if skeleton is None and hinted is not None and hinted == out["treedef"]:  # as ``outputs`` gives
                skeleton, count = "outputs", [hinted.num_leaves]
            if path is not None and skeleton is not None:
                _save(path, compiled, leaves, skeleton, count[0], self._fn.__qualname__)
        if key is not None:
            with self._lock:
                self._programs[key] = (program, keep)
                while len(self._programs) > KEPT:
                    self._programs.popitem(last=False)
        return functools.partial(program, leaves)

    def in_memory(self) -> int:
        """How many of its programs this process keeps in memory (at most ``KEPT``)."""
        with self._lock:
            return len(self._programs)

    def release(self) -> None:
        """Let go of the programs kept in memory (a later call loads them again from the disk)."""
        with self._lock:
            self._programs.clear()

    def __call__(self, *args, **kwargs):
        return self.prepare(*args, **kwargs)()


def release() -> None:
    """Let go of every stored program's executables kept in this process, as
    ``jax.clear_caches()`` does of JAX's (what the kept files on disk hold stays)."""
    for program in list(_instances):
        program.release()


def clear_caches() -> None:
    """Let go of every compiled program this process holds: JAX's (``jax.clear_caches()``) and
    the executables of phctl's stored programs. For a long-lived session (a notebook, a test
    worker) that compiles thousands of programs: each holds memory mappings of its own, and a
    process may hold at most ``vm.max_map_count`` of them. What the caches on disk hold stays,
    so a later call loads its program from there."""
    jax.clear_caches()
    release()


_F = TypeVar("_F", bound=Callable[..., Any])


@overload
def stored(fn: _F, *, outputs: Callable | None = None) -> _F: ...
@overload
def stored(fn: None = None, *, outputs: Callable | None = None) -> Callable[[_F], _F]: ...
def stored(fn=None, *, outputs=None):
    """``fn`` compiled as a whole, as ``eqx.filter_jit`` would, and kept between processes
    beside JAX's persistent cache (the module's docstring); typed as ``fn`` itself. Its outputs
    are rebuilt from their JSON skeleton (arrays, None, tuples), or, given ``outputs`` (a
    function of the arguments that returns the outputs' treedef without tracing, e.g. that of
    the parameters a training block returns), from that; otherwise the program is not kept."""
    if fn is None:
        return lambda f: cast(Any, StoredProgram(f, outputs))
    return cast(Any, StoredProgram(fn, outputs))

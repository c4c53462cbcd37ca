"""What the subcommands share: options, the store, console output, data checks.

Only typer and the standard library are imported at module level, so that
``phctl --help`` and usage errors answer without importing jax.
"""

from __future__ import annotations

import contextlib
import functools
from pathlib import Path
from typing import Annotated

import typer

from ..errors import InvalidInputError

StoreOption = Annotated[
    Path | None,
    typer.Option("--store", help="Store directory [default: $PHCTL_STORE, else ./.phctl].", show_default=False),
]
NameOption = Annotated[str | None, typer.Option("--name", help="Also name the new object (a ref in the store).")]
X64Option = Annotated[
    bool,
    typer.Option(
        "--x64",
        help="Compute in float64 (jax_enable_x64): slower, for precision float32 cannot resolve. "
        "Float64 models switch it on by themselves.",
    ),
]


def stderr_console():
    from rich.console import Console

    return Console(stderr=True, highlight=False, soft_wrap=True)


def stdout_console():
    from rich.console import Console

    return Console(highlight=False, soft_wrap=True)


def note(message: str) -> None:
    stderr_console().print(message)


def warn(message: str) -> None:
    stderr_console().print(f"[yellow]warning:[/yellow] {message}")


def emit(line: str) -> None:
    """A line on stdout (the last one a command prints is its result, e.g. a hash)."""
    typer.echo(line)


@contextlib.contextmanager
def native_stdout_to_stderr():
    """Meanwhile, send what native libraries write to file descriptor 1 to stderr.

    Gloo, the collectives of multi-process CPU runs, announces each connection on
    stdout; this keeps stdout to phctl's results (``emit``), as scripts expect.
    """
    import os
    import sys

    sys.stdout.flush()
    try:
        saved = os.dup(1)
    except OSError:  # no file descriptor 1 to redirect
        yield
        return
    os.dup2(2, 1)
    try:
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)


def open_store(store: Path | None):
    from ..io.store import Store, default_store_path

    return Store(default_store_path(store))


def check_name_early(name: str | None) -> None:
    if name is not None:
        from ..io.store import check_name

        check_name(name)


def check_output_path(path: Path | None, suffixes: tuple[str, ...] = ()) -> None:
    """Refuse an output path that cannot be written, before any work is done."""
    if path is None:
        return
    parent = path.parent if str(path.parent) else Path(".")
    if not parent.is_dir():
        raise InvalidInputError(f"cannot write {path}: directory {parent} does not exist")
    if path.is_dir():
        raise InvalidInputError(f"cannot write {path}: it is a directory")
    if suffixes and path.suffix not in suffixes:
        raise InvalidInputError(f"{path}: expected a file ending in {' or '.join(suffixes)}")


def load_matrix(path: Path, what: str = "coupling"):
    """A dense matrix from a .npy file, refusing anything else with a clear message."""
    import numpy as np

    if not path.exists():
        raise InvalidInputError(f"{path}: no such file (the {what} matrix, saved with numpy.save)")
    try:
        arr = np.load(path, allow_pickle=False)
    except (ValueError, OSError, EOFError) as e:
        raise InvalidInputError(f"{path}: not a readable .npy array ({e})") from None
    if isinstance(arr, np.lib.npyio.NpzFile):
        arr.close()
        raise InvalidInputError(f"{path}: expected a .npy array, got an .npz archive")
    if arr.dtype.kind not in "fiub":
        raise InvalidInputError(f"{path}: the {what} matrix must hold real numbers, got dtype {arr.dtype}")
    if arr.ndim != 2:
        raise InvalidInputError(f"{path}: the {what} matrix must be 2-D, got shape {arr.shape}")
    arr = arr.astype(np.float64)
    if not np.all(np.isfinite(arr)):
        raise InvalidInputError(f"{path}: the {what} matrix contains NaN or inf")
    return arr


def load_coupling(path: Path):
    """C from a dense .npy, or a sparse .npz (scipy.sparse.save_npz's coo/csr/csc layout)."""
    if path.suffix != ".npz":
        return load_matrix(path)
    import numpy as np

    from ..systems import SparseCoupling

    if not path.exists():
        raise InvalidInputError(f"{path}: no such file (the coupling matrix)")
    try:
        with np.load(path, allow_pickle=False) as z:
            arrays = {k: z[k] for k in z.files}
    except (ValueError, OSError, EOFError) as e:
        raise InvalidInputError(f"{path}: not a readable .npz archive ({e})") from None
    try:
        fmt = arrays["format"].item()
        fmt = fmt.decode() if isinstance(fmt, bytes) else str(fmt)
        shape = tuple(int(v) for v in arrays["shape"])
        data = np.asarray(arrays["data"])
        if fmt == "coo":
            rows, cols = arrays["row"], arrays["col"]
        elif fmt in ("csr", "csc"):
            indptr, indices = arrays["indptr"], arrays["indices"]
            major = np.repeat(np.arange(len(indptr) - 1), np.diff(indptr))
            rows, cols = (major, indices) if fmt == "csr" else (indices, major)
        else:
            raise InvalidInputError(f"{path}: sparse format {fmt!r} is not supported; save it as coo, csr or csc")
    except KeyError as e:
        raise InvalidInputError(
            f"{path}: not a scipy.sparse .npz (missing {e}); save with scipy.sparse.save_npz"
        ) from None
    if len(shape) != 2 or data.dtype.kind not in "fiub":
        raise InvalidInputError(f"{path}: expected a 2-D real sparse matrix")
    rows, cols = np.asarray(rows, np.int64), np.asarray(cols, np.int64)
    if not (rows.shape == cols.shape == data.shape):
        raise InvalidInputError(f"{path}: row, column and data arrays differ in length")
    return SparseCoupling(shape, rows, cols, data.astype(np.float64))


def save_coupling(path: Path, C) -> None:
    """Write C atomically: dense .npy, or sparse .npz that scipy.sparse.load_npz reads."""
    import numpy as np

    from ..io.atomic import atomic_path
    from ..systems import SparseCoupling

    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            if path.suffix == ".npz":
                sc = C if isinstance(C, SparseCoupling) else SparseCoupling.from_dense(C)
                np.savez(
                    f,
                    format=np.array(b"coo"),
                    shape=np.array(sc.shape),
                    row=np.asarray(sc.rows, np.int32),
                    col=np.asarray(sc.cols, np.int32),
                    data=np.asarray(sc.vals, np.float64),
                )
            else:
                np.save(f, C.to_dense() if isinstance(C, SparseCoupling) else np.asarray(C))


def check_data_matches(model, data, path) -> None:
    """The data's state and control dimensions must be the model's."""
    if data.state_dim != model.state_dim:
        raise InvalidInputError(
            f"{path}: states have dimension {data.state_dim} but the model's state dimension is {model.state_dim}"
        )
    if data.controls is not None and data.control_dim != model.control_dim:
        raise InvalidInputError(
            f"{path}: controls have dimension {data.control_dim} but the model takes {model.control_dim} input(s)"
        )


def as_compute_dtype(*arrays, x64: bool = False):
    """Cast data for computation in float64 (``x64``) or float32, refusing values the dtype cannot hold."""
    import numpy as np

    dtype = np.dtype(np.float64 if x64 else np.float32)
    out = []
    for a in arrays:
        if a is None:
            out.append(None)
            continue
        with np.errstate(over="ignore"):
            b = np.asarray(a, dtype=dtype)
        if not np.all(np.isfinite(b)):
            hint = "rescale the data" if x64 else "rescale the data, or pass --x64"
            raise InvalidInputError(
                f"data values exceed {dtype.name}'s range (about {np.finfo(dtype).max:.2g}); {hint}"
            )
        out.append(b)
    return out


def as_float32(*arrays):
    """:func:`as_compute_dtype` for float32."""
    return as_compute_dtype(*arrays, x64=False)


def float64_objects(store, hashes) -> list[str]:
    """The objects among ``hashes`` (a composite's submodels and state term included) stored in float64."""
    from ..io.models import read_header

    found, seen, todo = [], set(), list(dict.fromkeys(hashes))
    while todo:
        h = todo.pop(0)
        if h in seen:
            continue
        seen.add(h)
        header = read_header(store, h)
        if header.get("kind") == "composite":
            if header.get("state_coupling", {}).get("dtype") == "float64":
                found.append(h)
            todo.extend(dict.fromkeys(header.get("submodels", [])))
        elif header.get("dtype") == "float64":
            found.append(h)
    return found


@contextlib.contextmanager
def compute_precision(x64: bool, store=None, hashes=(), *, announce: bool = True):
    """The one switch between float32 and float64 computation; yields whether it is float64.

    The body runs with ``jax_enable_x64`` on when ``x64`` is asked for, when JAX already
    runs in float64 (JAX_ENABLE_X64=1), or when a model among ``hashes`` is float64 (a
    one-line note says so, unless ``announce`` is off). The setting is restored after,
    so it never leaks into whatever runs next in the same process.
    """
    import jax

    wide = float64_objects(store, hashes) if store is not None else []
    if wide and not x64 and announce:
        note(f"computing in float64: model {wide[0][:12]} is stored in float64 (made with --x64)")
    if x64 or wide:
        with jax.enable_x64(True):
            yield True
    else:
        yield bool(jax.config.jax_enable_x64)


def with_precision(fn):
    """Run ``fn`` under :func:`compute_precision` of its ``x64`` keyword (passed on as the effective value)."""

    @functools.wraps(fn)
    def run(*args, x64: bool = False, **kwargs):
        with compute_precision(x64) as wide:
            return fn(*args, x64=wide, **kwargs)

    return run


def resolve_models(store, refs: list[str]):
    """Resolve refs and load them; returns (hashes, models) with shared objects shared.

    Under float64 (see :func:`compute_precision`) every model comes back in float64:
    float32 ones are cast up, exactly, so that mixed submodels compute in one dtype.
    """
    import jax

    from ..io.models import load_model

    cache: dict = {}
    hashes = [store.resolve(r) for r in refs]
    models = [load_model(store, h, cache) for h in hashes]
    if jax.config.jax_enable_x64:
        from ..simulation import to_float64

        wide = {id(m): to_float64(m) for m in models}
        models = [wide[id(m)] for m in models]
    return hashes, models


def input_warning(store, submodel_hashes: list[str], driven: list[bool] | None) -> str | None:
    """Name submodels that never saw a non-zero input but sit where an input is driven.

    ``driven[i]`` says whether subsystem i's input is driven (None: unknown, no data).
    """
    from ..io.models import read_header

    saw = {h: read_header(store, h).get("provenance", {}).get("saw_input", True) for h in set(submodel_hashes)}
    idle = [i + 1 for i, h in enumerate(submodel_hashes) if saw[h] is False and (driven is None or driven[i])]
    if not idle:
        return None
    which = index_ranges(idle)
    if driven is None:
        return (
            f"submodel(s) {which} never saw a non-zero input in training (their learned G is zero): "
            "an input applied to those subsystems will have no effect"
        )
    return (
        f"the data drive the input of subsystem(s) {which}, whose submodel(s) never saw a non-zero input "
        "in training (learned G is zero): that input will have no effect on the prediction"
    )


def driven_subsystems(data, control_dims: tuple[int, ...]) -> list[bool]:
    import numpy as np

    channels = data.driven_inputs()
    if channels.size == 0:
        return [False] * len(control_dims)
    o = np.concatenate([[0], np.cumsum(control_dims)]).astype(int)
    return [bool(channels[o[i] : o[i + 1]].any()) for i in range(len(control_dims))]


def store_composite(store, hashes: list[str], C, provenance: dict, name: str | None, state_coupling=None) -> str:
    """Write a composite object (and its name) under the store's writer lock.

    Under the lock gc cannot run, so checking that the submodels are still there
    makes sure the composite never references a deleted object.
    """
    from ..errors import StoreDamagedError
    from ..io.models import encode_composite

    with store.lock():
        gone = [h for h in dict.fromkeys(hashes) if not store.path_of(h).exists()]
        if gone:
            raise StoreDamagedError(f"submodel {gone[0][:12]} was removed while this command ran (by gc?); rerun it")
        digest = store.put(encode_composite(hashes, C, provenance, state_coupling))
        if name:
            store.set_ref(name, digest)
    return digest


def resolve_spec(spec: Path | None, items: list[str] | None, coupling, key: str):
    """Subsystems (``key`` = "spec" for simulate, "model" for compose) and C, from a
    system file or from the command line, not both.

    A system file is TOML::

        coupling = "chain"            # the paper's chain, or a .npy / .npz path (relative to the file)
        [[subsystem]]
        spec = "spring-mass-damper:m=1,k=1.2,b=1.7"   # what simulate builds
        model = "sub1"                                 # what compose uses
        count = 999
        [[subsystem]]
        spec = "spring-mass-damper:m=1,k=1.5,b=1.7"
        model = "sub2"
    """
    if spec is None:
        if not items:
            flag = "--subsystem" if key == "spec" else "REF..."
            raise InvalidInputError(f"give {flag} (and --coupling), or --spec FILE.toml")
        return items, coupling
    if items or coupling is not None:
        raise InvalidInputError("give --spec, or subsystems and --coupling on the command line, not both")
    import tomllib

    if not spec.is_file():
        raise InvalidInputError(f"{spec}: no such file (the system description)")
    try:
        doc = tomllib.loads(spec.read_text())
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as e:
        raise InvalidInputError(f"{spec}: not valid TOML ({e})") from None
    entries = doc.get("subsystem")
    if not isinstance(entries, list) or not entries:
        raise InvalidInputError(f"{spec}: needs at least one [[subsystem]] table")
    out = []
    for n, entry in enumerate(entries, start=1):
        if not isinstance(entry, dict) or not isinstance(entry.get(key), str):
            raise InvalidInputError(f'{spec}: [[subsystem]] number {n} needs {key} = "..."')
        count = entry.get("count", 1)
        if not isinstance(count, int) or count < 1:
            raise InvalidInputError(f"{spec}: [[subsystem]] number {n} has count {count!r}; need an integer >= 1")
        out.extend([entry[key]] * count)
    C = doc.get("coupling")
    if len(out) == 1 and C is None:
        return out, None
    if C == "chain":
        from ..systems import chain_coupling

        return out, chain_coupling(len(out), sparse=True)
    if not isinstance(C, str):
        raise InvalidInputError(f'{spec}: coupling must be "chain" or the path of a .npy / .npz file')
    return out, (spec.parent / C)


def index_ranges(indices: list[int]) -> str:
    """[1, 2, 3, 7, 9, 10] -> '1-3, 7, 9-10'."""
    parts, start = [], None
    for i, v in enumerate(indices):
        if start is None:
            start = v
        if i + 1 == len(indices) or indices[i + 1] != v + 1:
            parts.append(str(start) if start == v else f"{start}-{v}")
            start = None
    return ", ".join(parts)

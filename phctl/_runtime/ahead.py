"""Compiling a program on a worker thread while the main thread does other work.

XLA compiles in C++ without the GIL, and a command's programs are often known (by their
arguments' shapes) long before they run: the figures stored after training, for one, can
be compiled while the model trains. :func:`compile_ahead` starts that compilation; the
program's first call then finds it compiled (JAX keeps what ``lower(...).compile()``
made for the jitted function's later calls). It changes no result: the same program is
compiled, only earlier.
"""

from __future__ import annotations

import concurrent.futures

import jax


class Ahead:
    """A compilation in progress on a worker thread; :meth:`wait` before the program's first call
    (a call during it would compile the program a second time)."""

    def __init__(self, program, *args) -> None:
        x64 = bool(jax.config.read("jax_enable_x64"))  # thread-local in JAX: the worker needs it too

        def compile_it() -> None:
            with jax.enable_x64(x64):
                if hasattr(program, "prepare"):  # a stored program (``_runtime/stored.py``): loaded or compiled
                    program.prepare(*args)
                else:
                    program.lower(*args).compile()

        pool = concurrent.futures.ThreadPoolExecutor(1, thread_name_prefix="phctl-ahead")
        self._future = pool.submit(compile_it)
        pool.shutdown(wait=False)

    def wait(self) -> None:
        """Until the compilation ends. Its errors are not raised here: the program's call
        compiles it again and raises them where they belong."""
        concurrent.futures.wait([self._future])


def compile_ahead(program, *args) -> Ahead:
    """Start compiling ``program`` (a ``jax.jit``, ``eqx.filter_jit`` or ``stored`` function) for ``args``
    (arrays of the shapes and dtypes it will be called with, and the same static values)."""
    return Ahead(program, *args)

"""The command-line application, and the one place where errors become exit codes."""

from __future__ import annotations

import sys
from typing import Annotated

import typer
from typer.core import TyperCommand

from .. import __version__
from . import (
    bound,
    calibrate,
    chain_coupling,
    compose,
    control,
    demo,
    estimate,
    fit_coupling,
    import_csv,
    kinds,
    rollout,
    simulate,
    store,
    train,
)
from .command import Command


def _exit_codes() -> str:
    """The help's list of exit codes, from phctl.errors.EXIT_CODES (one source)."""
    import re

    from ..errors import EXIT_CODES

    short = {code: re.split(r" \(|:", meaning)[0] for code, meaning in EXIT_CODES.items()}  # before any detail
    return "Exit codes: " + "; ".join(f"{code} {meaning}" for code, meaning in short.items()) + "."


app = typer.Typer(
    name="phctl",
    help="Learn port-Hamiltonian neural network models of subsystems once; compose them into any system.",
    epilog=_exit_codes(),
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
    rich_markup_mode=None,  # plain help: flags show as flags (rich panels print every flag as <bool>)
    context_settings={"help_option_names": ["-h", "--help"]},
)


def _version(value: bool | None) -> None:
    if value:
        typer.echo(f"phctl {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: Annotated[
        bool | None, typer.Option("--version", callback=_version, is_eager=True, help="Print the version and exit.")
    ] = None,
    debug: Annotated[
        bool, typer.Option("--debug", help="Show Python tracebacks (may also follow a subcommand).")
    ] = False,
) -> None:
    """The root options (the help's exit codes come from phctl.errors.EXIT_CODES)."""


# One line each in 'phctl --help' (click cuts a docstring's first sentence at 45 characters).
app.command("simulate", short_help="Simulate a true system into an HDF5 file.")(simulate.simulate)
app.command("train", short_help="Train a PHNN submodel on one part's data.")(train.train)
app.command("compose", short_help="Join submodels through a known C.")(compose.compose)
app.command("fit-coupling", short_help="Fit C from a few composite transitions.")(fit_coupling.fit_coupling)
app.command("rollout", short_help="Predict trajectories; report the metrics.")(rollout.rollout)
app.command("calibrate", short_help="Fit an ensemble's band on held-out data.")(calibrate.calibrate)
app.command("estimate", short_help="Expected errors of a composite ensemble.")(estimate.estimate)
app.command("control", short_help="Drive a true plant through a model.")(control.control)
app.command("bound", short_help="Theorem 1's bound against the measured error.")(bound.bound)
app.command("chain-coupling", short_help="Write the chain C for K subsystems.")(chain_coupling.chain_coupling)
app.command("demo", short_help="The paper's experiment on sample_data/.")(demo.demo)
app.command("kinds", short_help="List the kinds of parts.")(kinds.kinds)
app.command("import-csv", short_help="Measurements in a long CSV to HDF5.")(import_csv.import_csv)
app.add_typer(store.app, name="store")
# Every subcommand refuses a repeated flag and a number out of range, before it runs.
for _info in (*app.registered_commands, *store.app.registered_commands):
    _info.cls = Command if _info.cls in (None, TyperCommand) else _info.cls


def _fail(label: str, message: str) -> None:
    # One line, whatever the message holds.
    sys.stderr.write(f"phctl: {label}: {' '.join(str(message).split())}\n")
    sys.stderr.flush()


def use_compilation_cache() -> None:
    """Keep XLA's compiled programs between runs in a cache directory (JAX's persistent cache).

    A second ``phctl train`` or ``rollout`` of the same shapes then skips compilation,
    seconds per command. The directory is ``$PHCTL_COMPILATION_CACHE``, else
    ``$XDG_CACHE_HOME/phctl/jax`` (``~/.cache/phctl/jax``); ``PHCTL_COMPILATION_CACHE=off``
    turns it off, and a ``JAX_COMPILATION_CACHE_DIR`` of the user's own wins. Entries are
    keyed by program, JAX version, backend and flags, and a cached program computes the
    same bits. Must run before jax is imported (it reads these at import); no jax here.
    """
    import os

    chosen = os.environ.get("PHCTL_COMPILATION_CACHE", "")
    if chosen.lower() in ("off", "0", "no", "false") or "JAX_COMPILATION_CACHE_DIR" in os.environ:
        return
    if not chosen:
        base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
        chosen = os.path.join(base, "phctl", "jax")
    try:
        os.makedirs(chosen, exist_ok=True)
    except OSError:
        return  # an unwritable home: run without the cache rather than fail
    if os.access(chosen, os.W_OK):
        os.environ["JAX_COMPILATION_CACHE_DIR"] = chosen
        os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")  # small programs add up


def main(argv: list[str] | None = None) -> int:
    """Run phctl with ``argv`` (default sys.argv[1:]) and return the exit code."""
    from typer._click import exceptions as click_exceptions

    from ..errors import PhctlError, UsageError
    from .options import with_flags

    use_compilation_cache()

    args = list(sys.argv[1:] if argv is None else argv)
    debug = "--debug" in args
    args = [a for a in args if a != "--debug"]
    command = typer.main.get_command(app)
    try:
        rv = command.main(args=args, prog_name="phctl", standalone_mode=False)
        return rv if isinstance(rv, int) else 0
    except click_exceptions.NoArgsIsHelpError as e:
        typer.echo(e.ctx.get_help() if e.ctx else "", err=True)
        return UsageError.exit_code
    except click_exceptions.UsageError as e:
        where = e.ctx.command_path if e.ctx else "phctl"
        _fail("usage error", f"{e.format_message()} (see '{where} --help')")
        return UsageError.exit_code
    except click_exceptions.ClickException as e:
        _fail("error", e.format_message())
        return e.exit_code
    except PhctlError as e:
        if debug:
            raise
        _fail(e.label, with_flags(str(e), e.params))
        return e.exit_code
    except (KeyboardInterrupt, typer.Abort):
        _fail("interrupted", "stopped before finishing; nothing partial was written")
        return 130
    except Exception as e:  # noqa: BLE001 - the boundary: a bug, reported in one line
        if debug:
            raise
        _fail("internal error", f"{type(e).__name__}: {e} (rerun with --debug for the traceback, and report it)")
        return 1


def run() -> None:
    """The ``phctl`` console script and ``python -m phctl``: :func:`main`, then :func:`exit_now`."""
    exit_now(main())


def exit_now(code: int) -> None:
    """End the process with ``code``: the exit handlers run (JAX's among them: a multi-process
    run leaves its coordinator), the standard streams are flushed, and the interpreter's
    teardown, which frees every module and XLA's compiled programs one by one, is skipped:
    0.4 to 1.3 s of a warm ``train`` (benchmarks/README.md, "A second recording in other
    units"). Everything phctl writes is closed before :func:`main` returns (``io/atomic.py``)."""
    import atexit
    import os

    try:
        atexit._run_exitfuncs()  # noqa: SLF001 - CPython's, the handlers sys.exit would run
        for stream in (sys.stdout, sys.stderr):
            stream.flush()
    except BaseException:  # noqa: BLE001 - a handler or a closed pipe fails: exit as Python would
        sys.exit(code)
    os._exit(code)

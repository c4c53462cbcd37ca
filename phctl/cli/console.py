"""The terminal: results on stdout, notes and warnings on stderr, the progress bar.

Only the standard library is imported at module level (rich when first used), so
that ``phctl --help`` answers without importing jax.
"""

from __future__ import annotations

import contextlib
import os
import sys
from collections.abc import Iterator

import typer

from ..report import OnBlock, Reporter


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


class ConsoleReporter(Reporter):
    """A workflow's notes and warnings on stderr, and its progress as a rich bar (unless quiet)."""

    def __init__(self, quiet: bool = False):
        self.quiet = quiet

    def note(self, message: str) -> None:
        note(message)

    def warn(self, message: str) -> None:
        warn(message)

    @contextlib.contextmanager
    def progress(self, label: str, total: int, start: int = 0) -> Iterator[OnBlock]:
        if self.quiet:
            yield lambda entry: None
            return
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

        columns = (TextColumn(label), BarColumn(), MofNCompleteColumn(), TextColumn("{task.fields[info]}"))
        with Progress(*columns, TimeElapsedColumn(), console=stderr_console(), transient=False) as bar:
            task = bar.add_task(label, total=total, completed=start, info="compiling")

            def on_block(entry: dict) -> None:
                info = f"loss {entry['train_loss']:.3e}"
                if "test_error" in entry:
                    info += f"  test {entry['test_error']:.3e}"
                bar.update(task, completed=entry["step"], info=info)

            yield on_block


@contextlib.contextmanager
def native_stdout_to_stderr() -> Iterator[None]:
    """Meanwhile, send what native libraries write to file descriptor 1 to stderr.

    Gloo, the collectives of multi-process CPU runs, announces each connection on
    stdout; this keeps stdout to phctl's results (``emit``), as scripts expect.
    """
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

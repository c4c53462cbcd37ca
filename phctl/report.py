"""How a workflow tells its caller what happens while it runs, without printing itself.

Only the standard library: the command line subclasses :class:`Reporter` without importing jax.
"""

from __future__ import annotations

import contextlib
import warnings
from collections.abc import Callable, Iterator


class PhctlWarning(UserWarning):
    """Something the user should know about a result (an idle input, an unidentifiable energy)."""


OnBlock = Callable[[dict], None]  # called with one training history entry per compiled block


class Reporter:
    """Notes, warnings and progress of a workflow; the default is quiet.

    Notes are dropped, warnings are raised as :class:`PhctlWarning` (Python's warnings
    machinery shows each once), and progress goes nowhere. The command line passes one
    that prints to the terminal (``phctl.cli.console.ConsoleReporter``).
    """

    def note(self, message: str) -> None:
        """Something worth a line on the terminal (what was resumed, what precision is used)."""

    def warn(self, message: str) -> None:
        """Something that may make the result wrong for the caller's purpose."""
        warnings.warn(message, PhctlWarning, stacklevel=3)

    @contextlib.contextmanager
    def progress(self, label: str, total: int, start: int = 0) -> Iterator[OnBlock]:
        """A context for a loop of ``total`` steps (``start`` already done), yielding a callback.

        The callback receives training history entries (``step``, ``train_loss``, maybe
        ``test_error``) as the loop passes them.
        """
        yield lambda entry: None


QUIET = Reporter()

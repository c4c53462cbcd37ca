"""The errors a user can cause, each with its own exit code.

Every failure that is the user's to fix is raised as a subclass of
:class:`PhctlError`. The command line turns it into one line on stderr and the
class's exit code; nothing else in phctl prints or exits.
"""

from __future__ import annotations


class PhctlError(Exception):
    """Base class: a message saying what is wrong and how to fix it.

    Arguments:
        message: one sentence, naming what is wrong and how to fix it.
        param: the parameter (or parameters) the message names, as the library calls
            them (``"steps must be >= 1"``, param="steps"). The command line writes each
            option's flag in place of its first mention (``--steps must be >= 1``); library
            callers see the names they passed.
    """

    exit_code: int = 1
    label: str = "error"

    def __init__(self, message: str = "", *, param: str | tuple[str, ...] | None = None):
        super().__init__(message)
        self.params: tuple[str, ...] = (param,) if isinstance(param, str) else tuple(param or ())


class UsageError(PhctlError):
    """The command line itself is wrong: an unknown option, a bad, out-of-range or non-finite value
    (out of range for the data too), an option repeated, options that contradict. From the
    library: a parameter the caller passed."""

    exit_code = 2
    label = "usage error"


class InvalidInputError(PhctlError):
    """The content of an input is invalid: a data file, coupling, system description, CSV or
    bundle, or dimensions that do not fit."""

    exit_code = 3
    label = "invalid input"


class ReferenceNotFoundError(PhctlError):
    """A model reference names no object, or more than one."""

    exit_code = 4
    label = "unknown model"


class StoreDamagedError(PhctlError):
    """A store object no longer matches its hash, or cannot be decoded."""

    exit_code = 5
    label = "store damaged"


class NumericalError(PhctlError):
    """Training or prediction produced NaN or inf."""

    exit_code = 6
    label = "numerical failure"


class VersionError(PhctlError):
    """A file or object was written by a newer phctl, in a format this one cannot read."""

    exit_code = 7
    label = "newer format"


class WriteFailedError(PhctlError):
    """An output could not be written (disk full, read-only, permissions); nothing was left."""

    exit_code = 8
    label = "write failed"


EXIT_CODES = {
    0: "success",
    1: "internal error (a bug in phctl: rerun with --debug and report the traceback)",
    UsageError.exit_code: "usage error: the command line is wrong",
    InvalidInputError.exit_code: "invalid input: a data file, coupling, system or dimension is wrong",
    ReferenceNotFoundError.exit_code: "unknown or ambiguous model reference",
    StoreDamagedError.exit_code: "store damage: an object does not match its hash",
    NumericalError.exit_code: "numerical failure: training or prediction diverged",
    VersionError.exit_code: "written by a newer phctl: upgrade phctl",
    WriteFailedError.exit_code: "an output could not be written (disk full, read-only, permissions)",
    130: "interrupted",
}

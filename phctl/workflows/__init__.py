"""The work of each command, as functions of paths, refs and options that return results.

The command line, ``phctl demo``, the examples and the tests call these; a command
module only declares options, calls one of them and prints. They never print: notes,
warnings and progress go to a :class:`phctl.report.Reporter` (by default, warnings only,
as :class:`PhctlWarning`).

The names are listed once, in ``__init__.pyi`` beside this file, and load on first use
(``lazy_loader``), so that ``phctl.workflows.store`` (the store verbs, which need no JAX)
answers without importing JAX.
"""

import lazy_loader as _lazy

__getattr__, __dir__, __all__ = _lazy.attach_stub(__name__, __file__)

"""Trajectory data in memory (states, controls, steps, lengths) and the draws of transitions
and windows from it. Reading and writing files is :mod:`phctl.io`'s.

The names are listed once, in ``__init__.pyi``, and load on first use (``lazy_loader``).
"""

import lazy_loader as _lazy

__getattr__, __dir__, __all__ = _lazy.attach_stub(__name__, __file__)

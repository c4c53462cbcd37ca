"""Fitting the composition matrix C (and the gains of known parts' couplings) from a few
transitions of a composite, with the submodels fixed (paper section 5.2).

The names are listed once, in ``__init__.pyi``, and load on first use (``lazy_loader``).
"""

import lazy_loader as _lazy

__getattr__, __dir__, __all__ = _lazy.attach_stub(__name__, __file__)

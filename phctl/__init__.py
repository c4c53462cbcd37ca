"""phctl: compositional learning of port-Hamiltonian neural network models.

The public API is listed once, in ``__init__.pyi`` beside this file; each name loads on
first use (``lazy_loader``), so that ``import phctl`` stays free of JAX until a name that
needs it is used.
"""

import lazy_loader as _lazy

__getattr__, __dir__, __all__ = _lazy.attach_stub(__name__, __file__)

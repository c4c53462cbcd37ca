"""Learned models: the port-Hamiltonian neural network (PHNN), its units and identifiability
check, and the learned state-dependent composition term.

The names are listed once, in ``__init__.pyi``, and load on first use (``lazy_loader``):
``PHNNConfig`` and ``Units`` need no JAX, so the command line reads their defaults cheaply.
"""

import lazy_loader as _lazy

__getattr__, __dir__, __all__ = _lazy.attach_stub(__name__, __file__)

"""Training a PHNN on the paper's one-step loss, or on windows of K steps.

Steps run as compiled blocks (``lax.scan``) with the data resident on the device;
evaluation and progress happen only between blocks. :func:`fit_ensemble` runs one block
for many seeds in one program, and a device mesh shares out a model's minibatches or an
ensemble's members. Every random choice comes from ``seed``: the minibatch of step s is
drawn with ``fold_in(key, s)``, so the result does not depend on the block size, and the
same data, options and seed give a bit-identical model. Held-out ``validate`` errors can
keep the best model and stop early (``TrainOptions.keep``, ``patience``); :func:`refine`
continues with full-batch L-BFGS.

The names are listed once, in ``__init__.pyi``, and load on first use (``lazy_loader``).
"""

import lazy_loader as _lazy

__getattr__, __dir__, __all__ = _lazy.attach_stub(__name__, __file__)

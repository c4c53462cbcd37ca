"""Run three programs through ``phctl._runtime.stored`` in this process; print, as JSON on the
last line, each one's result (its bytes, in hex) and the functions JAX traced.

``keyed`` and ``hinted`` are kept between processes (in ``$JAX_COMPILATION_CACHE_DIR``'s
phctl-programs): the second by the outputs' treedef its ``outputs`` gives. ``configured`` takes a model's
settings, kept by their repr (one program each). ``local`` takes a
function defined here, which has no stable description: it is compiled in the process, never kept."""

import json
import logging
import sys

import jax
import jax.numpy as jnp
import numpy as np

from phctl._runtime.stored import stored
from phctl.models import PHNNConfig

traced: list[str] = []


class Traces(logging.Handler):
    def emit(self, record: logging.LogRecord) -> None:
        message = record.getMessage()
        if message.startswith("Finished tracing "):
            traced.append(message[len("Finished tracing ") :].split(" for ")[0])


jax.config.update("jax_log_compiles", True)
logging.getLogger("jax").addHandler(Traces())


@stored
def keyed(x, scale, *, shift):
    """A Python float and a keyword become constants of the program; None and tuples in the outputs."""
    return jnp.sin(x) * scale + shift, (None, jnp.cumsum(x))


@stored(outputs=lambda state, x: jax.tree_util.tree_structure(({"a": 0, "b": 0}, 0)))
def hinted(state, x):
    """Outputs of a structure the JSON skeleton does not hold (a dict): the hint gives it."""
    return {"a": state["a"] * x.sum(), "b": state["b"] + 1.0}, jnp.exp(-x)


@stored
def configured(x, config):
    """A model's settings (a frozen dataclass of phctl's) as a static argument: described by its repr."""
    return x * config.state_dim + config.control_dim


@stored
def local(x, fn):
    return fn(x)


x = np.linspace(0.0, 1.0, 7, dtype=np.float32)
results = {
    "keyed": keyed(x, 2.5, shift=np.float32(0.25)),
    "hinted": hinted({"a": jnp.ones(()), "b": jnp.zeros(3)}, x),
    "local": local(x, lambda v: v * 3.0),
    "configured": configured(x, PHNNConfig(state_dim=4, control_dim=2)),
    "configured_other": configured(x, PHNNConfig(state_dim=6, control_dim=2)),
}
again = keyed(x + 1.0, 2.5, shift=np.float32(0.25))  # the same program, in this process
out: dict[str, object] = {
    name: [np.asarray(leaf).tobytes().hex() for leaf in jax.tree_util.tree_leaves(r)] for name, r in results.items()
}
out["hinted_type"] = type(results["hinted"][0]).__name__
out["again"] = np.asarray(again[0]).tobytes().hex()
print(json.dumps({"results": out, "traced": traced}))
sys.stdout.flush()

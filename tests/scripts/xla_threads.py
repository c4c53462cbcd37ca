"""Ask for one XLA thread for small steps as phctl does, multiply two matrices, and print how many
of this process's threads are XLA's CPU (Eigen) threads (Linux: counted through /proc)."""

import glob

from phctl._runtime.parallel import request_one_thread_for_small_steps

request_one_thread_for_small_steps(32)

import jax.numpy as jnp  # noqa: E402  (after the request: it must come before JAX starts its CPU backend)

(jnp.ones((300, 300)) @ jnp.ones((300, 300))).block_until_ready()
print(sum("XLAEigen" in open(task + "/comm").read() for task in glob.glob("/proc/self/task/*")))

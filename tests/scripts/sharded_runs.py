"""Sharded against unsharded, in a process with several CPU devices (XLA_FLAGS set by the caller):
one training data-parallel, ensemble members shared out over the devices, and a sharded
evaluation. Prints the differences as JSON on the last line."""

import dataclasses
import json

import numpy as np
from helpers.models import array_leaves, identical
from helpers.training import TRANSITIONS_CONFIG, TRANSITIONS_OPTIONS, transitions

from phctl._runtime.parallel import device_mesh, padded_count
from phctl.metrics import evaluate
from phctl.training import fit, fit_ensemble, init_model

mesh = device_mesh("all")
assert mesh is not None, "one device: set XLA_FLAGS=--xla_force_host_platform_device_count=2"
data = transitions()
# Noisy targets keep the gradients far above Adam's eps: near 1e-8 its normalised step
# would turn the rounding of a batch mean into a visible difference in the parameters.
noisy = transitions(noise=0.1)
plain = fit(init_model(TRANSITIONS_CONFIG, 0), noisy, 0.01, TRANSITIONS_OPTIONS)
sharded = fit(init_model(TRANSITIONS_CONFIG, 0), noisy, 0.01, TRANSITIONS_OPTIONS, mesh=mesh)
diff = max(float(np.max(np.abs(a - b))) for a, b in zip(array_leaves(plain.model), array_leaves(sharded.model)))
seeds = [0, 1, 2]  # three members on two devices: the last share is padded
members = fit_ensemble(
    [init_model(TRANSITIONS_CONFIG, s) for s in seeds], data, 0.01, TRANSITIONS_OPTIONS, seeds, mesh=mesh
)
alone = [
    fit(init_model(TRANSITIONS_CONFIG, s), data, 0.01, dataclasses.replace(TRANSITIONS_OPTIONS, seed=s)) for s in seeds
]
x = np.asarray(data[0][:15]).reshape(5, 3, 2)  # five short "trajectories"
u = np.zeros((5, 2, 1), np.float32)
m1, p1 = evaluate(plain.model, x, u, 0.01)
m2, p2 = evaluate(plain.model, x, u, 0.01, mesh=mesh)
print(
    json.dumps(
        {
            "devices": mesh.size,
            "padded": padded_count(3, mesh),
            "max_param_diff": diff,
            "identical_members": [identical(m.model, a.model) for m, a in zip(members, alone)],
            "rollout_diff": float(np.max(np.abs(np.asarray(p1) - np.asarray(p2)))),
            "metric_diff": max(abs(m1[k] - m2[k]) / max(abs(m1[k]), 1e-12) for k in m1),
        }
    )
)

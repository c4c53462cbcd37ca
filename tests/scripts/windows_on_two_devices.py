"""Multi-step windows over two CPU devices (XLA_FLAGS set by the caller): one model's windows split
over the devices against one device, and ensemble members shared out over the devices, each
keeping its own best model, against single runs. Prints the results as JSON on the last line."""

import dataclasses
import json

import jax
import numpy as np
from helpers.models import array_leaves
from helpers.training import WINDOWS_CONFIG, rough_windows, scripted, selection

from phctl._runtime.parallel import device_mesh
from phctl.training import Monitor, TrainOptions, fit, fit_ensemble, init_model

data = rough_windows(3)
opts = TrainOptions(steps=40, batch_size=8, horizon=(3, 3))
one = fit(init_model(WINDOWS_CONFIG, 0), data, 0.05, opts).model
split = fit(init_model(WINDOWS_CONFIG, 0), data, 0.05, opts, mesh=device_mesh(2)).model
diff = max(float(np.max(np.abs(a - b), initial=0.0)) for a, b in zip(array_leaves(one), array_leaves(split)))
values = [[9.0, 3.0, 1.0, 2.0, 2.5], [9.0, 3.0, 2.9, 2.8, 0.5]]  # the starts first, then steps 10 .. 40
calls = []


def validate(model):  # the members' models arrive in seed order at each validation
    calls.append(0)
    return values[(len(calls) - 1) % 2][(len(calls) - 1) // 2]


best = TrainOptions(steps=40, batch_size=8, horizon=(3, 3), keep="best")
members = fit_ensemble(
    [init_model(WINDOWS_CONFIG, s) for s in (0, 1)],
    data,
    0.05,
    best,
    [0, 1],
    mesh=device_mesh(2),
    monitor=Monitor(validate=validate, eval_every=10),
)
same = []
for seed, member in enumerate(members):
    single = fit(
        init_model(WINDOWS_CONFIG, seed),
        data,
        0.05,
        dataclasses.replace(best, seed=seed),
        monitor=Monitor(validate=scripted(values[seed])[0], eval_every=10),
    ).model
    same.append(all(bool(np.array_equal(a, b)) for a, b in zip(array_leaves(member.model), array_leaves(single))))
print(
    json.dumps(
        {
            "devices": len(jax.devices()),
            "diff": diff,
            "same": same,
            "best": [selection(m)["best_step"] for m in members],
        }
    )
)

"""``train --restarts N``: N seeds trained in one program, the one of the lowest validation error
stored, equal to that seed's own run bit for bit; and the combinations it refuses."""

from __future__ import annotations

import numpy as np
import pytest

from phctl.io.models import load_model, read_header
from phctl.io.store import Store


def _leaves(model) -> list[np.ndarray]:
    import equinox as eqx
    import jax

    return [np.asarray(leaf) for leaf in jax.tree_util.tree_leaves(eqx.filter(model, eqx.is_array))]


def test_restarts_store_the_seed_of_the_lowest_validation_error_as_its_own_run(cli, small_data, tmp_path):
    data, st = small_data["dir"] / "s1.h5", tmp_path / "st"
    common = ("train", "--data", data, "--steps", "60", "--val-fraction", "0.25", "--store", st, "-q")
    code, out, err = cli(*common, "--restarts", "3", "--seed", "4", "--name", "best")
    assert code == 0, err
    assert len(out.split()) == 1  # one model stored, not an ensemble
    store = Store(st)
    record = read_header(store, store.resolve("best"))["provenance"]["restarts"]
    assert record["seeds"] == [4, 5, 6]
    errors = record["validation_errors"]
    assert record["chosen"] == [4, 5, 6][int(np.argmin(errors))]
    assert "restarts: validation error by seed 4: " in err
    assert f"stored seed {record['chosen']}'s model" in err
    code, out, _ = cli("store", "ls", "--store", st)
    assert code == 0
    assert f"seed {record['chosen']} (best of 3 restarts)" in out

    code, out, err = cli(*common, "--seed", str(record["chosen"]), "--name", "alone")
    assert code == 0, err
    alone = read_header(store, store.resolve("alone"))["provenance"]
    assert alone["validation"]["best_error"] == min(errors)  # the member's figure is its own run's
    assert "restarts" not in alone
    listed = cli("store", "ls", "--store", st)[1]
    assert listed.count("restarts)") == 1  # the plain run's row says none
    for a, b in zip(
        _leaves(load_model(store, store.resolve("best"))),
        _leaves(load_model(store, store.resolve("alone"))),
        strict=True,
    ):
        np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize(
    ("flags", "says"),
    [
        (["--restarts", "0", "--val-fraction", "0.25"], "restarts must be >= 1"),
        (["--restarts", "2"], "give --val-fraction"),
        (["--restarts", "2", "--val-fraction", "0.25", "--seeds", "0-1"], "give one or the other"),
        (["--restarts", "2", "--val-fraction", "0.25", "--refine", "5"], "leave out --restarts"),
    ],
)
def test_train_refuses_bad_restarts(cli, small_data, tmp_path, flags, says):
    code, _, err = cli(
        "train", "--data", small_data["dir"] / "s1.h5", "--steps", "5", "--store", tmp_path / "st", *flags
    )
    assert code == 2, err
    assert says in err
    assert len(err.strip().splitlines()) == 1
    assert not (tmp_path / "st").exists()


def test_an_unnamed_ensemble_still_stores_every_member(cli, small_data, tmp_path):
    """--seeds without --name (restarts share its code path): a hash per member, then the ensemble's."""
    code, out, err = cli("train", "--data", small_data["dir"] / "s1.h5", "--steps", "5", "--seeds", "0-1",
                         "--store", tmp_path / "st", "-q")  # fmt: skip
    assert code == 0, err
    assert len(out.split()) == 3


def test_a_diverged_restart_is_recorded_as_null_and_printed_as_such():
    from phctl.workflows.training import restarts_line

    line = restarts_line({"seeds": [3, 4], "validation_errors": [0.0125, None], "chosen": 3})
    assert line == "restarts: validation error by seed 3: 0.0125, 4: not finite; stored seed 3's model"

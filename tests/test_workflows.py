"""The workflow layer as a library: the same objects as the command line, errors that name
parameters, and a quiet default reporter that still raises warnings."""

import json
import subprocess
import sys
import warnings

import numpy as np
import pytest
from helpers.scripts import last_json, run_script

from phctl import workflows
from phctl.errors import InvalidInputError
from phctl.io.store import Store
from phctl.report import Reporter


class Recorder(Reporter):
    def __init__(self):
        self.notes, self.warnings, self.progress_calls = [], [], []

    def note(self, message):
        self.notes.append(message)

    def warn(self, message):
        self.warnings.append(message)


def test_train_gives_the_object_the_command_line_stored(cli, small_data, tmp_path):
    store = tmp_path / "store"
    code, out, _ = cli("train", "--data", small_data["dir"] / "s1.h5", "--steps", "60", "--store", store, "-q")
    assert code == 0
    report = Recorder()
    result = workflows.train(
        small_data["dir"] / "s1.h5", options=workflows.TrainOptions(steps=60), store=store, report=report
    )
    (model,) = result.models
    assert model.hash == out.split()[-1]  # the same bytes, so the same object
    assert Store(store).list_objects() == [model.hash]
    assert model.provenance["training"]["steps"] == 60
    assert model.identifiability.identifiable
    assert report.notes[-1].startswith("trained 60 steps")


def test_compose_fit_and_rollout_return_results(small_data, tmp_path):
    store = small_data["store"]
    composed = workflows.compose(["m1", "m2"], small_data["C"], store=store, report=Recorder())
    assert composed.state_dim == 4
    assert len(composed.submodels) == 2
    fitted = workflows.fit_coupling(["m1", "m2"], small_data["dir"] / "c.h5", transitions=8, store=store)
    assert fitted.C is not None  # a constant C was fitted
    assert fitted.C.shape == (4, 4)
    np.testing.assert_array_equal(fitted.C, -fitted.C.T)
    scored = workflows.rollout(fitted.hash, small_data["dir"] / "c.h5", store=store)
    assert scored.kind == "composite"
    assert scored.predicted.shape == (4, 61, 4)
    assert 0 < scored.metrics["one_step_error"] < scored.metrics["identity_one_step_error"]


def test_library_errors_name_parameters_and_the_cli_names_flags(cli, small_data):
    with pytest.raises(InvalidInputError, match="^steps must be >= 1") as e:
        workflows.TrainOptions(steps=0)
    assert e.value.params == ("steps",)
    code, _, err = cli("train", "--data", small_data["dir"] / "s1.h5", "--steps", "0")
    assert code == 3
    assert "--steps must be >= 1" in err
    with pytest.raises(InvalidInputError, match="^learning_rate must be > 0"):
        workflows.TrainOptions(learning_rate=-1.0)
    code, _, err = cli("train", "--data", small_data["dir"] / "s1.h5", "--lr", "-1")
    assert code == 3
    assert "--lr must be > 0" in err


def test_the_default_reporter_raises_warnings(small_data, tmp_path):
    # m1 never saw an input (s1.h5 is unforced); an input applied to it would do nothing.
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        workflows.compose(["m1", "m2"], small_data["C"], store=small_data["store"])
    assert [w.category for w in caught] == [workflows.PhctlWarning]
    assert "never saw a non-zero input" in str(caught[0].message)


def test_closed_choices_are_usage_errors_and_flags_print_as_flags(cli):
    code, _, err = cli("train", "--data", "x.h5", "--schedule", "linear")
    assert code == 2
    assert "'linear' is not one of 'cosine', 'constant'" in err
    p = subprocess.run([sys.executable, "-m", "phctl", "train", "--help"], capture_output=True, text=True)
    assert "--schedule <cosine|constant>" in p.stdout
    assert "--hamiltonian <general|separable>" in p.stdout
    assert "<bool>" not in p.stdout
    p = subprocess.run([sys.executable, "-m", "phctl", "--help"], capture_output=True, text=True)
    assert "<bool>" not in p.stdout
    assert "--version" in p.stdout


def test_command_modules_do_no_work_themselves():
    """A command module imports typer and phctl's cli helpers at the top, and the work lazily."""
    import ast
    from pathlib import Path

    for path in sorted((Path(__file__).parents[1] / "phctl" / "cli").glob("*.py")):
        tree = ast.parse(path.read_text())
        for node in tree.body:
            if isinstance(node, ast.ImportFrom) and node.level == 0:
                assert node.module in ("__future__", "pathlib", "typing", "collections.abc"), (path.name, node.module)
            if isinstance(node, ast.ImportFrom) and node.level == 2:  # from ..x import
                assert node.module in ("errors", "report", None), (path.name, node.module)
            if isinstance(node, ast.Import):
                assert all(a.name in ("typer", "contextlib", "enum", "os", "sys") for a in node.names), path.name


def test_store_verbs_and_help_answer_without_importing_jax(tmp_path):
    p = run_script("main_without_jax.py", json.dumps(["--help"]), json.dumps(["store", "ls", "--store", str(tmp_path)]))
    assert last_json(p) == {"codes": [0, 0], "jax_imported": False}, p.stdout + p.stderr


def test_architecture_has_the_form_fields_and_defaults_of_phnn_config():
    """Architecture repeats PHNNConfig's fields but the dimensions and the units (which come from
    the data): they must not drift apart."""
    import dataclasses

    from phctl.phnn import PHNNConfig

    data_fields = ("state_dim", "control_dim", "units")
    form = {f.name: f.default for f in dataclasses.fields(PHNNConfig) if f.name not in data_fields}
    assert {f.name: f.default for f in dataclasses.fields(workflows.Architecture)} == form
    assert workflows.Architecture().config(4, 2) == PHNNConfig(4, 2)

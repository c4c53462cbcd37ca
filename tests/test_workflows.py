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
from phctl.errors import UsageError
from phctl.io.store import Store
from phctl.report import PhctlWarning, Reporter
from phctl.training import TrainOptions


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
    result = workflows.train(small_data["dir"] / "s1.h5", options=TrainOptions(steps=60), store=store, report=report)
    (model,) = result.models
    assert model.hash == out.split()[-1]  # the same bytes, so the same object
    assert Store(store).list_objects() == [model.hash]
    assert model.provenance["training"]["steps"] == 60
    assert model.identifiability.identifiable
    assert report.notes[-1].startswith("trained 60 steps")


@pytest.mark.slow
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
    with pytest.raises(UsageError, match="^steps must be >= 1") as e:
        TrainOptions(steps=0)
    assert e.value.params == ("steps",)
    code, _, err = cli("train", "--data", small_data["dir"] / "s1.h5", "--steps", "0")
    assert code == 2
    assert "--steps must be >= 1" in err
    with pytest.raises(UsageError, match="^learning_rate must be a finite number > 0"):
        TrainOptions(learning_rate=-1.0)
    code, _, err = cli("train", "--data", small_data["dir"] / "s1.h5", "--lr", "-1")
    assert code == 2
    assert "--lr must be a finite number > 0" in err


def test_the_default_reporter_raises_warnings(small_data, tmp_path):
    # m1 never saw an input (s1.h5 is unforced); an input applied to it would do nothing.
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        workflows.compose(["m1", "m2"], small_data["C"], store=small_data["store"])
    assert [w.category for w in caught] == [PhctlWarning]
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
    """A command module imports typer and phctl's cli helpers at the top, and the work lazily;
    at most the option classes whose defaults and choices it reads (NumPy, no JAX), by their
    packages' public names (which load on first use: ``--help`` imports no JAX, see below)."""
    import ast
    from pathlib import Path

    for path in sorted((Path(__file__).parents[1] / "phctl" / "cli").glob("*.py")):
        tree = ast.parse(path.read_text())
        for node in tree.body:
            if isinstance(node, ast.ImportFrom) and node.level == 0:
                # typer's own command class and its click (cli/command.py's Command subclasses them)
                modules = ("__future__", "pathlib", "typing", "collections.abc", "typer.core", "typer._click")
                assert node.module in modules, (path.name, node.module)
            if isinstance(node, ast.ImportFrom) and node.level == 2:  # from ..x import
                allowed = (
                    "errors",
                    "report",
                    "models",  # PHNNConfig, ModelForm and the closed choices (models/_config.py)
                    "training",  # TrainOptions and its choices (training/_options.py)
                    "workflows",  # control's choices (workflows/_control_options.py)
                    "_runtime.numbers",  # the flags' numbers checked in the compute dtype (NumPy, no JAX)
                    None,
                )
                assert node.module in allowed, (path.name, node.module)
            if isinstance(node, ast.Import):
                allowed = ("typer", "collections", "contextlib", "dataclasses", "enum", "os", "sys")
                assert all(a.name in allowed for a in node.names), path.name


def test_store_verbs_and_help_answer_without_importing_jax(tmp_path):
    p = run_script("main_without_jax.py", json.dumps(["--help"]), json.dumps(["store", "ls", "--store", str(tmp_path)]))
    assert last_json(p) == {"codes": [0, 0], "jax_imported": False}, p.stdout + p.stderr


@pytest.mark.slow
def test_the_model_form_is_phnn_configs_fields_the_rest_at_its_defaults(small_data, tmp_path):
    """A ``ModelForm`` has PHNNConfig's fields but the data's (dimensions, units); what it leaves
    out keeps PHNNConfig's defaults, and a field it does not have is a TypeError where it is built."""
    import dataclasses

    from phctl.models import ModelForm, PHNNConfig

    fields = {f.name for f in dataclasses.fields(PHNNConfig)} - {"state_dim", "control_dim", "units"}
    assert {f.name for f in dataclasses.fields(ModelForm)} == fields
    store = tmp_path / "store"
    result = workflows.train(
        small_data["dir"] / "s1.h5",
        form=ModelForm(width=8, hamiltonian="separable"),
        options=TrainOptions(steps=20),
        store=store,
    )
    header = workflows.store.show(result.models[0].hash, store=store).header
    assert header["config"] == PHNNConfig(2, 1, width=8, hamiltonian="separable").to_json()
    with pytest.raises(TypeError, match="widht"):
        ModelForm(widht=8)  # type: ignore[call-arg]


def test_command_line_defaults_are_the_library_defaults():
    """``phctl train``'s defaults are read from PHNNConfig and TrainOptions, not written again."""
    import dataclasses

    import typer

    from phctl.cli.app import app
    from phctl.models import PHNNConfig

    command = typer.main.get_command(app).commands["train"]  # type: ignore[attr-defined]
    given = {p.name: p.default for p in command.params}
    for f in dataclasses.fields(PHNNConfig):  # (--units is how to treat them, not PHNNConfig's units)
        if f.name in given and given[f.name] is not None and f.name != "units":
            assert given[f.name] == f.default, f.name
    for f in dataclasses.fields(TrainOptions):
        name = {"learning_rate": "lr"}.get(f.name, f.name)
        if name in given and f.name != "horizon":
            assert given[name] == f.default, f.name

"""Coordinate names wherever coordinates are chosen (issue 40): train's --periodic,
--dissipation-on and --input-on take the data file's names, which resolve to the same indices
(the same model, the same hash); models record the names; rollout and control plots label
with them and title with the model's name. The data are written here, by scipy and h5py or
by import-csv, not by phctl's simulate."""

import json

import h5py
import numpy as np
import pytest
from scipy.integrate import solve_ivp

NAMES = ["theta1", "theta2", "omega1", "omega2"]
TINY = ("--steps", "20", "--width", "8", "--depth", "1", "--no-quadratic", "-q")


def _pendulums(torque: float):
    """Two uncoupled damped pendulums (q1, q2, p1, p2), both driven by one torque."""

    def f(_t, x):
        q, p = x[:2], x[2:]
        return np.concatenate([p, -np.sin(q) - 0.1 * p + torque])

    return f


def _trajectories(n_traj: int = 4, steps: int = 40, dt: float = 0.05):
    rng = np.random.default_rng(0)
    states, controls = [], []
    t = np.arange(steps + 1) * dt
    for _ in range(n_traj):
        u = float(rng.uniform(-0.5, 0.5))
        sol = solve_ivp(_pendulums(u), (0, t[-1]), rng.uniform(-1, 1, 4), t_eval=t, rtol=1e-9, atol=1e-9)
        states.append(sol.y.T)
        controls.append(np.full((steps, 1), u))
    return np.array(states), np.array(controls), dt


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    """The same trajectories twice: with the coordinates' names recorded, and without."""
    d = tmp_path_factory.mktemp("names")
    states, controls, dt = _trajectories()
    for name, names in (("named.h5", NAMES), ("plain.h5", None)):
        with h5py.File(d / name, "w") as f:
            f["states"], f["controls"] = states, controls
            f.attrs["dt"] = dt
            if names is not None:
                f.attrs["coordinates"] = json.dumps(names)
    return d


@pytest.fixture(scope="module")
def trained(files):
    """Models of named.h5 chosen by names and by indices, and of plain.h5 by indices."""
    from phctl.cli import main

    store = files / "store"
    hashes = {}
    for key, data, choice in (
        (
            "names",
            "named.h5",
            ("--periodic", "theta1,theta2", "--dissipation-on", "omega2", "--input-on", "omega1,omega2"),
        ),
        ("indices", "named.h5", ("--periodic", "1,0", "--dissipation-on", "3", "--input-on", "2,3")),
        ("plain", "plain.h5", ("--periodic", "0,1", "--dissipation-on", "3", "--input-on", "2,3")),
    ):
        args = ["train", "--data", str(files / data), *choice, *TINY, "--name", key, "--store", str(store)]
        out = _run(main, args)
        hashes[key] = out.strip().splitlines()[-1]
    return store, hashes


def _run(main, args) -> str:
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main(args) == 0
    return buf.getvalue()


@pytest.mark.slow
def test_names_resolve_to_the_indices_and_the_same_model(trained, cli):
    store, hashes = trained
    assert hashes["names"] == hashes["indices"]  # bit for bit: one object
    code, out, err = cli("store", "show", "names", "--store", store)
    assert code == 0, err
    header = json.loads(out)
    assert header["config"]["periodic"] == "0,1"
    assert header["config"]["dissipation_on"] == "3"
    assert header["config"]["input_on"] == "momenta"
    assert header["provenance"]["coordinates"] == NAMES
    assert "coordinates theta1, theta2, omega1, omega2" in err
    assert "R: mlp on 3 (omega2)" in err
    assert err.count("\n") == 1, err


def test_a_file_without_names_trains_and_stores_as_before(trained):
    """The plain file's model differs from the named one's only by the recorded names."""
    from phctl.io.models import decode
    from phctl.io.store import open_store

    store, hashes = trained
    st = open_store(store)
    named, payload = decode(st.get(hashes["names"]))
    plain, plain_payload = decode(st.get(hashes["plain"]))
    assert "coordinates" not in plain["provenance"]
    assert named["provenance"].pop("coordinates") == NAMES
    assert named == plain
    assert payload == plain_payload
    encoded = json.dumps(plain, sort_keys=True, separators=(",", ":")).encode() + b"\n" + plain_payload
    assert encoded == st.get(hashes["plain"])


@pytest.mark.parametrize(
    ("flag", "value"),
    [("--periodic", "theta1,theta3"), ("--dissipation-on", "omega3"), ("--input-on", "omega1,speed")],
)
def test_an_unknown_name_is_one_line_listing_the_files_names(cli, files, flag, value):
    code, out, err = cli("train", "--data", files / "named.h5", flag, value, *TINY, "--store", files / "refused")
    assert code == 3, err
    assert out == ""
    assert err.count("\n") == 1, err
    assert flag in err
    assert "names no coordinate" in err
    assert "theta1, theta2, omega1, omega2" in err
    assert not (files / "refused").exists()


@pytest.mark.parametrize("flag", ["--periodic", "--dissipation-on", "--input-on"])
def test_a_name_where_the_file_records_none_says_so(cli, files, flag):
    code, out, err = cli("train", "--data", files / "plain.h5", flag, "theta1", *TINY, "--store", files / "refused")
    assert code == 3, err
    assert out == ""
    assert err.count("\n") == 1, err
    assert flag in err
    assert "records no coordinate names" in err
    assert not (files / "refused").exists()


def test_the_keywords_and_indices_pass_as_they_are():
    from phctl.models import ModelForm
    from phctl.workflows._naming import name_coordinates  # one private function, tested alone

    form = ModelForm(dissipation_on="momenta", input_on="all", periodic="0", width=8)
    assert name_coordinates(form, NAMES, "d.h5") == form
    assert name_coordinates(form, None, "d.h5") == form
    named = ModelForm(dissipation_on="omega1, 3", periodic="theta2", input_on="momenta")
    assert name_coordinates(named, NAMES, "d.h5") == ModelForm(dissipation_on="2,3", periodic="1", input_on="momenta")
    # Out-of-range indices are left for the config, which says what the range is.
    assert name_coordinates(ModelForm(periodic="7"), NAMES, "d.h5") == ModelForm(periodic="7")


def _captured(monkeypatch) -> list:
    """The figures phctl would write, kept open to read."""
    import phctl.io.plot as plot

    figures = []
    monkeypatch.setattr(plot, "save_figure", lambda fig, path, **_: figures.append(fig))
    return figures


def _pendulum_csv(path) -> None:
    """A driven damped pendulum (theta, p = m l^2 omega; m = l = 1) under a held torque, in long format."""
    rng = np.random.default_rng(1)
    rows = ["run,t,theta,p,torque"]
    for run in range(3):
        u = float(rng.uniform(-0.5, 0.5))
        t = np.arange(41) * 0.05
        sol = solve_ivp(
            lambda _t, x, u=u: [x[1], -9.81 * np.sin(x[0]) - 0.1 * x[1] + u],
            (0, t[-1]),
            rng.uniform(-1, 1, 2),
            t_eval=t,
            rtol=1e-9,
            atol=1e-9,
        )
        rows += [f"{run},{float(ti)!r},{float(q)!r},{float(p)!r},{u!r}" for ti, q, p in zip(t, *sol.y)]
    path.write_text("\n".join(rows) + "\n")


def test_import_csv_names_train_label_rollout_and_control_plots(cli, tmp_path, monkeypatch):
    _pendulum_csv(tmp_path / "arm.csv")
    data, store = tmp_path / "arm.h5", ("--store", tmp_path / "store")
    code, _, err = cli("import-csv", tmp_path / "arm.csv", data, "--time", "t", "--states", "theta,p",
                       "--controls", "torque", "--trajectory", "run")  # fmt: skip
    assert code == 0, err
    code, out, err = cli("train", "--data", data, "--periodic", "theta", *TINY, "--name", "arm", *store)
    assert code == 0, err
    digest = out.strip().splitlines()[-1]

    figures = _captured(monkeypatch)
    code, out, err = cli("rollout", digest[:10], "--data", data, "--plot", tmp_path / "r.png", "--json", *store)
    assert code == 0, err
    assert json.loads(out)["coordinates"] == ["theta", "p"]
    (fig,) = figures
    shown = [ax for ax in fig.axes if ax.get_visible()]
    assert [ax.get_title(loc="left") for ax in shown] == ["theta", "p"]
    assert [ax.get_ylabel() for ax in shown] == ["theta", "p"]
    assert fig.get_suptitle().startswith("phnn arm on arm.h5, trajectory 0")  # the name, not the hash

    spec = tmp_path / "arm.toml"
    spec.write_text('[[part]]\nname = "arm"\nspec = "pendulum:b=0.1"\nmodel = "arm"\n')
    code, _, err = cli("control", digest, "--spec", spec, "--target", "arm.theta=0.3", "--controller", "damping",
                       "--steps", "5", "--x0", "0.5,0", "--dt", "0.05", "--plot", tmp_path / "c.png", *store)  # fmt: skip
    assert code == 0, err
    _, fig = figures
    top, bottom = fig.axes
    assert top.get_legend_handles_labels()[1] == ["arm.theta", "arm.p"]
    assert bottom.get_legend_handles_labels()[1] == ["arm.torque"]
    assert bottom.get_ylabel() == "arm.torque"
    assert fig.get_suptitle() == "damping through model arm, trajectory 0"

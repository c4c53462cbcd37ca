"""Wiring parts by name: the C a system file makes, known parts in composites, fitting only
the unknown gains, and every bad system file refused in one line with nothing written."""

import json
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import cli_power_rounding, power_rounding, power_violation

from phctl.coupling import fit_gains
from phctl.errors import InvalidInputError
from phctl.io.store import Store
from phctl.models import PHNNConfig
from phctl.systems import Composite, check_coupling, parse_subsystem
from phctl.systems.wiring import Connection, Wiring
from phctl.training import init_model

MOTOR = "dc-motor:L=0.5,R=1,K=0.8,J=0.1,b=0.05"
PENDULUM = "pendulum:m=0.3,l=0.5,b=0.02"


def motor_arm(gain: float | None = -1.0):
    parts = tuple(parse_subsystem(s) for s in (MOTOR, "spring:k=2", PENDULUM))
    connections = (Connection("shaft.dq", "motor.p", 1.0), Connection("shaft.dq", "arm.p", gain))
    return Wiring(("motor", "shaft", "arm"), parts, connections)


def test_the_wiring_makes_a_skew_c_with_zero_diagonal_blocks(x64):
    w = motor_arm()
    C = np.asarray(w.coupling().to_dense())
    check_coupling(w.coupling(), (2, 1, 2))
    np.testing.assert_array_equal(C, -C.T)
    assert w.coordinates == ["motor.phi", "motor.p", "shaft.dq", "arm.theta", "arm.p"]
    assert C[2, 1] == 1.0
    assert C[2, 4] == -1.0
    assert np.count_nonzero(C) == 4
    # The twist's rate is the motor's angular velocity minus the arm's; the torque acts on both.
    composite = Composite(list(w.parts), w.coupling())
    x = jnp.asarray([0.1, 0.2, 0.3, 0.4, 0.5])
    f = np.asarray(composite.vector_field(x, jnp.asarray([0.0, 0.0])))
    assert math.isclose(f[2], 0.2 / 0.1 - 0.5 / (0.3 * 0.5**2), rel_tol=1e-12)
    assert math.isclose(f[1] - np.asarray(w.parts[0].vector_field(x[:2], jnp.zeros(1)))[1], -2 * 0.3, rel_tol=1e-12)


def test_a_composite_of_known_and_learned_parts_is_passive(x64):
    w = motor_arm()
    learned = jax.tree_util.tree_map(
        lambda a: a.astype(jnp.float64) if isinstance(a, jax.Array) else a, init_model(PHNNConfig(2, 1), 3)
    )
    composite = Composite([learned, w.parts[1], w.parts[2]], w.coupling())
    rng = np.random.default_rng(0)
    for _ in range(20):
        x, u = jnp.asarray(rng.normal(size=5)), jnp.asarray(rng.normal(size=2))
        assert power_violation(composite, x, u) <= power_rounding(composite, x, u)  # -h R h <= 0, rounded


@pytest.mark.parametrize("method", ["rk4", "euler"])
def test_fit_gains_recovers_the_unknown_gain_from_one_transition(x64, method):
    w = motor_arm(gain=None)
    true = Composite(list(w.parts), motor_arm().coupling())
    from phctl.simulation import simulate_system

    rng = np.random.default_rng(1)
    data = simulate_system(true, rng.uniform(-1, 1, (2, 5)), rng.uniform(-1, 1, (2, 20, 2)), 0.01)
    assert data.controls is not None
    x, u, xn = data.states[:1, 5], data.controls[:1, 5], data.states[:1, 6]
    unknown = [(w.index("shaft.dq"), w.index("arm.p"))]
    (g,) = fit_gains(list(w.parts), x, u, xn, 0.01, w.coupling(), unknown, method)
    assert abs(g + 1.0) < (1e-9 if method == "rk4" else 5e-2)


@pytest.mark.parametrize(
    ("names", "connections", "message"),
    [
        (("motor", "motor", "arm"), (), "used twice"),
        (("Motor", "shaft", "arm"), (), "must match"),
        (("motor", "shaft", "arm"), (Connection("shaft.dq", "shaft.dq", 1.0),), "to itself"),
        (("motor", "shaft", "arm"), (Connection("motor.phi", "motor.p", 1.0),), "inside part motor"),
        (("motor", "shaft", "arm"), (Connection("shaft.q", "motor.p", 1.0),), "a spring has dq"),
        (("motor", "shaft", "arm"), (Connection("axle.dq", "motor.p", 1.0),), "unknown coordinate 'axle.dq'"),
        (("motor", "shaft", "arm"), (Connection("shaft.dq", "motor.p", math.inf),), "gain of inf"),
        (
            ("motor", "shaft", "arm"),
            (Connection("shaft.dq", "motor.p", 1.0), Connection("motor.p", "shaft.dq", 2.0)),
            "same pair",
        ),
    ],
)
def test_bad_wirings_are_refused(names, connections, message):
    parts = tuple(parse_subsystem(s) for s in (MOTOR, "spring:k=2", PENDULUM))
    with pytest.raises(InvalidInputError, match=message):
        Wiring(names, parts, connections)


def _file(path, parts, connections):
    lines = []
    for p in parts:
        lines.append("[[part]]")
        lines.extend(
            f"{k} = {json.dumps(v)}" if not isinstance(v, bool) else f"{k} = {str(v).lower()}" for k, v in p.items()
        )
    for c in connections:
        lines.append("[[connect]]")
        lines.extend(
            f"{k} = {v if isinstance(v, str) and v in ('nan', 'inf') else json.dumps(v)}" for k, v in c.items()
        )
    path.write_text("\n".join(lines) + "\n")
    return path


KNOWN = [
    {"name": "motor", "spec": MOTOR, "known": True},
    {"name": "shaft", "spec": "spring:k=2", "known": True},
    {"name": "arm", "spec": PENDULUM, "known": True},
]
WIRES = [{"a": "shaft.dq", "b": "motor.p", "gain": 1.0}, {"a": "shaft.dq", "b": "arm.p", "gain": -1.0}]


@pytest.mark.slow
def test_known_parts_through_the_cli(cli, tmp_path):
    """Every part known: simulate, compose, fit the one unknown gain, roll out, move by bundle."""
    store = tmp_path / "store"
    true = _file(tmp_path / "true.toml", KNOWN, WIRES)
    fit = _file(tmp_path / "fit.toml", KNOWN, [WIRES[0], {**WIRES[1], "gain": "fit"}])
    data = tmp_path / "c.h5"
    code, _, err = cli(
        "simulate",
        data,
        "--spec",
        true,
        "--trajectories",
        "4",
        "--steps",
        "100",
        "--control",
        "sine",
        "--control-on",
        "1",
    )
    assert code == 0, err
    code, out, err = cli("compose", "--spec", true, "--name", "known", "--store", store)
    assert code == 0, err
    code, out, err = cli("fit-coupling", "--spec", fit, "--data", data, "--name", "fitted", "--store", store)
    assert code == 0, err
    assert "fitted gain shaft.dq ~ arm.p = -1" in err
    header = json.loads(cli("store", "show", "fitted", "--store", store)[1])
    (gain,) = header["provenance"]["fitted_gains"].values()
    assert abs(gain + 1) < 1e-5  # exact parts: only float32 limits the fit
    assert [p["name"] for p in header["provenance"]["parts"]] == ["motor", "shaft", "arm"]
    code, out, _ = cli("rollout", "known", "--data", data, "--json", "--out", tmp_path / "p.h5", "--store", store)
    metrics = json.loads(out)
    assert metrics["coordinates"] == ["motor.phi", "motor.p", "shaft.dq", "arm.theta", "arm.p"]
    assert metrics["rollout_error"] < 1e-4 * metrics["mean_state_norm"]  # the true system, in float32
    from phctl.io.hdf5 import read_trajectories

    assert read_trajectories(tmp_path / "p.h5").meta["coordinates"] == metrics["coordinates"]
    kinds = sorted(json.loads(line)["kind"] for line in cli("store", "ls", "--json", "--store", store)[1].splitlines())
    assert kinds == ["composite", "composite", "known", "known", "known"]
    from phctl.io.models import decode

    st = Store(store)
    known = [decode(st.get(d))[0] for d in st.list_objects() if decode(st.get(d))[0]["kind"] == "known"]
    assert sorted(h["system"]["kind"] for h in known) == ["dc-motor", "pendulum", "spring"]
    assert {h["format_version"] for h in known} == {2}  # an older phctl says "upgrade", not "damaged"
    assert cli("store", "verify", "--store", store)[0] == 0
    assert cli("store", "export", "fitted", "-o", tmp_path / "b.tar", "--store", store)[0] == 0
    other = tmp_path / "other"
    assert cli("store", "import", tmp_path / "b.tar", "--store", other)[0] == 0
    code, out2, _ = cli("rollout", "fitted", "--data", data, "--json", "--store", other)
    assert (
        json.loads(out2)["one_step_error"]
        == json.loads(cli("rollout", "fitted", "--data", data, "--json", "--store", store)[1])["one_step_error"]
    )
    assert len(Store(other).list_objects()) == 4  # the composite and its three known parts


@pytest.mark.slow  # two trainings; benchmarks/parts.py measures the same at full size
def test_learned_parts_with_a_fitted_gain(cli, tmp_path):
    """Motor and pendulum learned from their own data, the shaft known, the arm's gain fitted."""
    store = tmp_path / "store"
    for name, spec, seed in (("motor", MOTOR, 1), ("arm", PENDULUM, 2)):
        d = tmp_path / f"{name}.h5"
        assert cli("simulate", d, "-s", spec, "--trajectories", "40", "--control", "sine", "--seed", seed)[0] == 0
        code, _, err = cli(
            "train", "--data", d, "--structure-of", spec, "--steps", "3000", "--name", name, "--store", store, "-q"
        )
        assert code == 0, err
    parts = [
        {"name": "motor", "spec": MOTOR, "model": "motor"},
        KNOWN[1],
        {"name": "arm", "spec": PENDULUM, "model": "arm"},
    ]
    true = _file(tmp_path / "true.toml", KNOWN, WIRES)
    fit = _file(tmp_path / "fit.toml", parts, [WIRES[0], {**WIRES[1], "gain": "fit"}])
    data = tmp_path / "c.h5"
    assert (
        cli("simulate", data, "--spec", true, "--trajectories", "10", "--control", "sine", "--control-on", "1")[0] == 0
    )
    code, out, err = cli("fit-coupling", "--spec", fit, "--data", data, "--name", "fitted", "--store", store)
    assert code == 0, err
    (gain,) = json.loads(cli("store", "show", "fitted", "--store", store)[1])["provenance"]["fitted_gains"].values()
    assert abs(gain + 1) < 0.05
    m = json.loads(cli("rollout", "fitted", "--data", data, "--json", "--store", store)[1])
    assert m["one_step_error"] < 0.05 * m["identity_one_step_error"]
    assert m["max_power_violation"] <= cli_power_rounding(m, terms=5 + 2)  # 5 states, 2 inputs: zero, rounded


@pytest.mark.parametrize(
    ("edit", "command", "message"),
    [
        (lambda p, c: ([{**p[0], "spec": "motor:K=1"}, *p[1:]], c), "compose", "unknown subsystem kind 'motor'"),
        (lambda p, c: ([{**p[0], "spec": "dc-motor:Q=1"}, *p[1:]], c), "compose", "bad parameter 'Q=1'"),
        (lambda p, c: ([p[0], {**p[1], "name": "motor"}, p[2]], c), "compose", "used twice"),
        (lambda p, c: (p, [{**c[0], "a": "shaft.twist"}]), "compose", "a spring has dq"),
        (lambda p, c: (p, [{**c[0], "b": "shaft.dq"}]), "compose", "to itself"),
        (lambda p, c: (p, [{"a": "motor.phi", "b": "motor.p", "gain": 1.0}]), "compose", "inside part motor"),
        (lambda p, c: (p, [{**c[0], "gain": "nan"}]), "compose", "gain of nan"),
        (lambda p, c: ([{"name": "shaft", "known": True}], []), "compose", "known = true needs spec"),
        (lambda p, c: ([{**p[0], "known": False}, *p[1:]], c), "compose", "needs model"),
        (
            lambda p, c: ([{**p[0], "known": False, "model": "m1"}, *p[1:]], c),
            "compose",
            "has 2 state dimension(s) and 1",
        ),
        (lambda p, c: (p, [{**c[0], "gain": "fit"}]), "compose", "fit it with phctl fit-coupling"),
        (lambda p, c: (p, [{**c[0], "gain": "fit"}]), "simulate", "simulate needs every gain"),
    ],
)
def test_bad_system_files_are_one_line_exit_3_and_write_nothing(cli, small_data, tmp_path, edit, command, message):
    parts, connections = edit([dict(p) for p in KNOWN], [dict(c) for c in WIRES])
    spec = _file(tmp_path / "s.toml", parts, connections)
    store = small_data["store"]
    if message.startswith("has 2 state"):  # a pendulum-shaped model where the 2-D motor belongs is fine; use the spring
        parts = [KNOWN[0], {"name": "shaft", "spec": "spring:k=2", "model": "m1"}, KNOWN[2]]
        spec = _file(tmp_path / "s.toml", parts, connections)
        message = "model 'm1' of part 'shaft' has 2 state dimension(s)"
    before = sorted(Store(store).list_objects())
    args = (
        ("simulate", tmp_path / "x.h5", "--spec", spec)
        if command == "simulate"
        else ("compose", "--spec", spec, "--store", store)
    )
    code, out, err = cli(*args)
    assert code == 3, err
    assert message in err
    assert len(err.strip().splitlines()) == 1
    assert sorted(Store(store).list_objects()) == before
    assert not (tmp_path / "x.h5").exists()


def test_idle_input_warnings_count_every_part(cli, small_data, tmp_path):
    """A learned part that never saw an input, third in the file behind two known ones: the
    warning names subsystem 3, as the composite counts, and ignores the known parts."""
    parts = [*KNOWN[:2], {"name": "arm", "spec": PENDULUM, "model": "m1"}]  # m1 was trained unforced
    spec = _file(tmp_path / "s.toml", parts, WIRES)
    data = tmp_path / "c.h5"
    true = _file(tmp_path / "true.toml", KNOWN, WIRES)
    assert (
        cli(
            "simulate",
            data,
            "--spec",
            true,
            "--trajectories",
            "2",
            "--steps",
            "20",
            "--control",
            "sine",
            "--control-on",
            "3",
        )[0]
        == 0
    )
    code, _, err = cli("compose", "--spec", spec, "--data", data, "--store", tmp_path / "store")
    assert code == 4  # m1 lives in small_data's store
    code, _, err = cli("compose", "--spec", spec, "--data", data, "--store", small_data["store"])
    assert code == 0, err
    assert "drive the input of subsystem(s) 3," in err

"""The kinds of parts: their structure (float64 identities), their equations against
hand-written ODEs integrated by scipy, their specs, and training as a kind."""

import json

import h5py
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.integrate import solve_ivp

from phctl.errors import InvalidInputError
from phctl.systems import KINDS, parse_subsystem

SPECS = {
    "spring-mass-damper": "spring-mass-damper:m=1.3,k=0.7,b=0.4",
    "spring-mass-damper-linear": "spring-mass-damper:m=1.3,k=0.7,b=0.4,law=linear",
    "duffing": "duffing:m=0.8,k=1.5,a=0.6,b=0.2",
    "pendulum": "pendulum:m=0.3,l=0.5,b=0.02",
    "rlc": "rlc:L=0.5,C=0.2,R=0.3",
    "dc-motor": "dc-motor:L=0.5,R=1,K=0.8,J=0.1,b=0.05",
    "spring": "spring:k=2",
}


def by_hand(spec: str):
    """The part's ODE written out from its physics, not from its H, J, R, G."""
    part = parse_subsystem(spec)
    v = part.params()
    if part.kind == "spring-mass-damper":
        m, k, b, law = v["m"], v["k"], v["b"], v.get("law", "cubic")
        friction = (lambda qd: b * qd**3) if law == "cubic" else (lambda qd: b * qd)
        return lambda x, u: [x[1] / m, -k * x[0] - friction(x[1] / m) + u[0]]
    if part.kind == "duffing":
        m, k, a, b = v["m"], v["k"], v["a"], v["b"]
        return lambda x, u: [x[1] / m, -k * x[0] - a * x[0] ** 3 - b * x[1] / m + u[0]]
    if part.kind == "pendulum":
        m, length, g, b = v["m"], v["l"], v["g"], v["b"]
        inertia = m * length**2
        return lambda x, u: [x[1] / inertia, -m * g * length * np.sin(x[0]) - b * x[1] / inertia + u[0]]
    if part.kind == "rlc":
        L, C, R = v["L"], v["C"], v["R"]
        return lambda x, u: [x[1] / L, -x[0] / C - R * x[1] / L + u[0]]
    if part.kind == "dc-motor":
        L, R, K, J, b = v["L"], v["R"], v["K"], v["J"], v["b"]
        return lambda x, u: [-R * x[0] / L - K * x[1] / J + u[0], K * x[0] / L - b * x[1] / J]
    return lambda x, u: [0.0]


@pytest.mark.parametrize("spec", SPECS.values(), ids=SPECS.keys())
def test_structure_is_port_hamiltonian_and_equations_are_the_physics(spec, x64):
    part = parse_subsystem(spec)
    rng = np.random.default_rng(0)
    for _ in range(5):
        x = jnp.asarray(rng.uniform(-1, 1, part.state_dim))
        u = jnp.asarray(rng.uniform(-1, 1, part.control_dim))
        J, R = np.asarray(part.structure(x)), np.asarray(part.dissipation(x))
        np.testing.assert_array_equal(J, -J.T)
        np.testing.assert_array_equal(R, R.T)
        assert np.linalg.eigvalsh(R).min() >= 0
        assert float(part.power_violation(x, u)) <= 1e-15
        np.testing.assert_allclose(
            part.vector_field(x, u), by_hand(spec)(np.asarray(x), np.asarray(u)), rtol=1e-12, atol=1e-14
        )
    assert len(part.coordinates) == part.state_dim
    assert len(part.inputs) == part.control_dim


@pytest.mark.parametrize("kind", ["pendulum", "dc-motor", "rlc", "spring-mass-damper-linear"])
def test_simulate_matches_scipy(cli, tmp_path, kind):
    spec = SPECS[kind]
    out = tmp_path / "d.h5"
    code, _, err = cli("simulate", out, "-s", spec, "--trajectories", "3", "--steps", "200", "--seed", "4")
    assert code == 0, err
    with h5py.File(out) as f:
        states, dt = f["states"][()], float(f.attrs["dt"])
        system = json.loads(f.attrs["system"])
    assert system["kind"] == parse_subsystem(spec).kind
    field = by_hand(spec)
    for x0, traj in zip(states[:, 0], states):
        sol = solve_ivp(
            lambda t, x: field(x, [0.0]),
            (0, 200 * dt),
            x0,
            method="DOP853",
            rtol=1e-11,
            atol=1e-12,
            t_eval=np.arange(201) * dt,
        )
        np.testing.assert_allclose(traj, sol.y.T, atol=1e-6)  # RK4's own error at dt = 0.01


def test_the_paper_part_describes_itself_as_before():
    assert parse_subsystem("spring-mass-damper:m=1,k=1.2,b=1.7").describe() == {
        "kind": "spring-mass-damper",
        "params": {"m": 1.0, "k": 1.2, "b": 1.7},
    }
    linear = parse_subsystem("spring-mass-damper:law=linear").describe()
    assert linear["params"]["law"] == "linear"


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ("motor:K=1", "unknown subsystem kind 'motor'"),
        ("pendulum:length=1", "bad parameter 'length=1' for pendulum"),
        ("pendulum:l=0", "pendulum needs l > 0"),
        ("rlc:R=-1", "rlc needs R >= 0"),
        ("duffing:a=x", "must be a number"),
        ("spring-mass-damper:law=quadratic", "must be one of cubic, linear"),
        ("dc-motor:K=nan", "dc-motor needs K > 0"),
    ],
)
def test_bad_specs_are_refused_in_one_line(cli, tmp_path, spec, message):
    with pytest.raises(InvalidInputError, match=message.replace("(", r"\(")):
        parse_subsystem(spec)
    code, out, err = cli("simulate", tmp_path / "x.h5", "-s", spec)
    assert code == 3
    assert message in err
    assert len(err.strip().splitlines()) == 1
    assert not (tmp_path / "x.h5").exists()


def test_kinds_lists_every_kind(cli):
    code, out, _ = cli("kinds", "--json")
    assert code == 0
    rows = [json.loads(line) for line in out.splitlines()]
    assert [r["kind"] for r in rows] == list(KINDS)
    motor = next(r for r in rows if r["kind"] == "dc-motor")
    assert motor["coordinates"] == ["phi", "p"]
    assert motor["inputs"] == ["voltage"]
    assert {p["name"]: p["default"] for p in motor["parameters"]} == {"L": 0.5, "R": 1.0, "K": 0.8, "J": 0.1, "b": 0.05}
    code, out, _ = cli("kinds")
    assert code == 0
    assert "pendulum" in out
    assert "theta, p" in out


def test_train_structure_of_takes_the_kinds_form(cli, tmp_path):
    spec = SPECS["dc-motor"]
    data, store = tmp_path / "m.h5", tmp_path / "store"
    assert cli("simulate", data, "-s", spec, "--trajectories", "8", "--steps", "100", "--control", "sine")[0] == 0
    code, out, err = cli("train", "--data", data, "--structure-of", spec, "--steps", "200", "--store", store, "-q")
    assert code == 0, err
    code, shown, _ = cli("store", "show", out.split()[-1], "--store", store)
    header = json.loads(shown)
    config = header["config"]
    assert config["structure"] == "custom"
    assert config["dissipation_on"] == "all"  # 0,1: both of its coordinates
    assert config["dissipation_diagonal"] is True
    assert config["hamiltonian"] == "separable"
    assert config["input_on"] == "0"
    assert header["provenance"]["part"]["kind"] == "dc-motor"
    assert header["provenance"]["part"]["coordinates"] == ["phi", "p"]
    assert header["provenance"]["identifiability"]["free_directions"] == 0
    from phctl.io.models import load_model
    from phctl.io.store import Store

    model = load_model(Store(store), header["hash"])
    np.testing.assert_allclose(np.asarray(model.J), [[0, -0.8], [0.8, 0]], rtol=1e-7)
    # The wrong part's data, and flags that --structure-of already sets, are refused.
    code, _, err = cli("train", "--data", data, "--structure-of", "spring:k=1", "--store", store)
    assert code == 3
    assert "a spring has 1 (dq)" in err
    code, _, err = cli("train", "--data", data, "--structure-of", spec, "--hamiltonian", "general")
    assert code == 2
    assert "--structure-of sets what --hamiltonian would" in err
    code, _, err = cli("train", "--data", data, "--structure-of", spec, "--structure", "canonical")
    assert code == 2
    assert "--structure-of sets what --structure would" in err

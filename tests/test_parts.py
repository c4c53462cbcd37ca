"""The kinds of parts: their structure (float64 identities), their equations against
hand-written ODEs integrated by scipy, their specs, and training as a kind."""

import json

import equinox as eqx
import h5py
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import h5, power_rounding, power_violation, rounding
from helpers.models import load_phnn
from scipy.integrate import solve_ivp

from phctl.errors import InvalidInputError, UsageError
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
        assert np.linalg.eigvalsh(R).min() >= -rounding(np.float64, np.abs(R).sum(), terms=len(R))  # eigvalsh's own
        assert power_violation(part, x, u) <= power_rounding(part, x, u)  # -h R h <= 0, up to rounding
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
        states, dt = h5.array(f, "states"), h5.number(f, "dt")
        system = json.loads(h5.text(f, "system"))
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


@pytest.mark.slow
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
    from phctl.io.store import Store

    model = load_phnn(Store(store), header["hash"])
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


def test_angles_make_every_network_periodic_in_them(x64):
    import jax

    from phctl.models import PHNN, PHNNConfig

    rng = np.random.default_rng(3)
    for config in (
        PHNNConfig(2, 1, periodic="0", hamiltonian="separable", dissipation_on="1", input="mlp"),
        PHNNConfig(4, 2, periodic="2,0", input="mlp"),
    ):
        model = PHNN(config, key=jax.random.PRNGKey(0))
        x = jnp.asarray(rng.normal(size=config.state_dim))
        # one program each, for both shifts (op by op, each call dispatched every operation)
        functions = [eqx.filter_jit(f) for f in (model.hamiltonian, model.grad_hamiltonian, model.dissipation,
                                                 model.input_matrix)]  # fmt: skip
        for turns in (1, -3):
            shift = jnp.zeros(config.state_dim).at[jnp.asarray(config.angles)].set(2 * np.pi * turns)
            for f in functions:
                np.testing.assert_allclose(f(x + shift), f(x), rtol=0, atol=1e-12)
        other = next(i for i in range(config.state_dim) if i not in config.angles)
        assert abs(float(model.hamiltonian(x.at[other].add(2 * np.pi)) - model.hamiltonian(x))) > 1e-6
    assert "periodic" not in PHNNConfig(2, 1).to_json()  # configs from before keep their JSON and hashes
    assert PHNNConfig(4, 2, periodic=" 2, 0").to_json()["periodic"] == "0,2"
    with pytest.raises(UsageError, match=r"indices must lie in 0\.\.1"):
        PHNNConfig(2, 1, periodic="2")
    with pytest.raises(UsageError, match="state indices"):
        PHNNConfig(2, 1, periodic="theta")
    assert parse_subsystem(SPECS["pendulum"]).training_form()["periodic"] == "0"
    assert "periodic" not in parse_subsystem(SPECS["dc-motor"]).training_form()


@pytest.mark.slow
def test_a_pendulum_is_trained_periodic_in_its_angle(cli, tmp_path):
    from phctl.io.models import load_model
    from phctl.io.store import Store

    data, store = tmp_path / "arm.h5", tmp_path / "store"
    assert (
        cli("simulate", data, "-s", SPECS["pendulum"], "--trajectories", "4", "--steps", "50", "--control", "sine")[0]
        == 0
    )
    code, out, err = cli(
        "train", "--data", data, "--structure-of", SPECS["pendulum"], "--steps", "50", "--store", store, "-q"
    )
    assert code == 0, err
    digest = out.split()[-1]
    header = json.loads(cli("store", "show", digest, "--store", store)[1])
    assert header["config"]["periodic"] == "0"
    model = load_model(Store(store), digest)
    x = jnp.asarray([0.4, -0.2], jnp.float32)
    np.testing.assert_allclose(
        model.grad_hamiltonian(x + jnp.asarray([2 * np.pi, 0])), model.grad_hamiltonian(x), atol=1e-5
    )
    code, _, err = cli(
        "train", "--data", data, "--structure-of", SPECS["pendulum"], "--periodic", "0", "--store", store
    )
    assert code == 2
    assert "--structure-of sets what --periodic would" in err
    code, _, err = cli("train", "--data", data, "--periodic", "2", "--store", tmp_path / "other")
    assert code == 2
    assert "periodic indices must lie in 0..1 (the state dimension is 2)" in err
    assert len(err.strip().splitlines()) == 1
    assert not (tmp_path / "other").exists() or not any((tmp_path / "other" / "objects").rglob("*"))

"""`--velocities`: parts whose state is (positions, velocities), with a learned mass in J."""

import json

import equinox as eqx
import h5py
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import h5, power_rounding, power_violation
from scipy.integrate import solve_ivp

from phctl.errors import UsageError
from phctl.io.models import encode_phnn, load_model
from phctl.io.store import Store
from phctl.models import PHNN, PHNNConfig
from phctl.systems import Composite, SpringMassDamper, check_coupling


def _with_masses(model: PHNN, masses) -> PHNN:
    return eqx.tree_at(lambda m: m.log_mass, model, jnp.log(jnp.asarray(masses, model.J.dtype)))


@pytest.mark.parametrize("structure", ["canonical", "interleaved"])
def test_structure_is_exactly_skew_with_the_inverse_masses(x64, structure):
    config = PHNNConfig(4, 1, structure=structure, velocities=True)
    model = _with_masses(PHNN(config, key=jax.random.PRNGKey(0)), [2.0, 0.5])
    J = np.asarray(model.structure(jnp.ones(4)))
    assert J.dtype == np.float64
    np.testing.assert_array_equal(J, -J.T)  # exactly, not to a tolerance
    expected = np.zeros((4, 4))
    for (q, v), w in zip(zip(config.positions, config.momenta), (0.5, 2.0)):
        expected[q, v], expected[v, q] = w, -w
    np.testing.assert_allclose(J, expected, rtol=1e-15)
    np.testing.assert_allclose(np.asarray(model.mass), [2.0, 0.5], rtol=1e-15)


def test_with_units_the_mass_is_in_the_data_units_and_j_its_inverse(x64):
    """Standardised data: log_mass is the standardised mass, J holds the data units' M^-1 = 1 / mass."""
    from phctl.models import Units

    units = Units(center=(0.0,) * 4, scale=(100.0, 20.0, 300.0, 50.0), control_scale=(1.0,), time_scale=0.5,
                  energy_scale=7.0)  # fmt: skip
    model = _with_masses(PHNN(PHNNConfig(4, 1, velocities=True, units=units), key=jax.random.PRNGKey(4)), [2.0, 0.5])
    J = np.asarray(model.structure(jnp.ones(4)))
    np.testing.assert_array_equal(J, -J.T)
    mass = np.asarray(model.mass)
    np.testing.assert_allclose([J[0, 2], J[1, 3]], 1.0 / mass, rtol=1e-14)
    # M^-1 = exp(-log_mass) s_q s_v / (time_scale energy_scale)
    np.testing.assert_allclose(1.0 / mass, [0.5 * 100 * 300 / 3.5, 2.0 * 20 * 50 / 3.5], rtol=1e-14)


def test_velocity_and_momentum_parts_compose_and_stay_passive(x64):
    """A learned velocity part coupled to a true momentum part (and to another velocity part):
    dH/dt - y.u <= 0 up to float64 rounding at random states and inputs."""
    velocity = _with_masses(
        PHNN(PHNNConfig(2, 1, dissipation="constant", velocities=True), key=jax.random.PRNGKey(1)), [1.7]
    )
    other = _with_masses(PHNN(PHNNConfig(2, 1, velocities=True), key=jax.random.PRNGKey(2)), [0.6])
    C = np.zeros((6, 6))
    C[1, 2], C[2, 1] = 1.0, -1.0  # velocity part's v pushes the spring-mass-damper's q
    C[3, 5], C[5, 3] = 0.7, -0.7
    check_coupling(C, (2, 2, 2))
    composite = Composite([velocity, SpringMassDamper(1.0, 1.2, 0.5), other], C)
    rng = np.random.default_rng(0)
    for _ in range(20):
        x, u = jnp.asarray(rng.normal(size=6)), jnp.asarray(rng.normal(size=3))
        assert power_violation(composite, x, u) <= power_rounding(composite, x, u)


def test_velocities_are_stored_and_loaded_and_leave_other_configs_as_they_were(tmp_path):
    plain = PHNNConfig(2, 1)
    assert "velocities" not in plain.to_json()  # models of before keep their hashes
    config = PHNNConfig(2, 1, velocities=True)
    assert config.to_json()["velocities"] is True
    model = _with_masses(PHNN(config, key=jax.random.PRNGKey(3)), [3.0])
    store = Store(tmp_path)
    digest = store.put(encode_phnn(model, {}))
    loaded = load_model(store, digest)
    assert loaded.config == config
    np.testing.assert_array_equal(np.asarray(loaded.mass), np.asarray(model.mass))
    x = jnp.asarray([0.3, -0.2])
    np.testing.assert_array_equal(
        np.asarray(loaded.vector_field(x, jnp.ones(1))), np.asarray(model.vector_field(x, jnp.ones(1)))
    )


def test_velocities_need_pairs_not_a_structure_file():
    with pytest.raises(UsageError, match="velocities needs"):
        PHNNConfig(2, 1, structure="custom", velocities=True)


def _two_masses(t, x):  # m1 = 1, m2 = 1.5, walls k = 3 and 2, coupling 1.5, light damping
    q1, q2, v1, v2 = x
    f1 = -3.0 * q1 - 1.5 * (q1 - q2) - 0.05 * v1
    f2 = -2.0 * q2 - 1.5 * (q2 - q1) - 0.05 * v2
    return [v1, v2, f1 / 1.0, f2 / 1.5]


@pytest.mark.slow
def test_cli_learns_the_mass_ratio_of_two_bodies_measured_as_velocities(cli, tmp_path):
    """Two unequal masses recorded as (q1, q2, v1, v2) by scipy: with --velocities the learned
    masses have the true ratio 1.5 (H and M share one scale, so the ratio is what the data fix);
    the canonical J cannot hold unequal masses at all."""
    dt = 0.05
    rng = np.random.default_rng(0)
    states = []
    for _ in range(8):
        x0 = rng.uniform(-1, 1, 4)
        sol = solve_ivp(_two_masses, (0, 60 * dt), x0, t_eval=np.arange(61) * dt, rtol=1e-10, atol=1e-12)
        states.append(sol.y.T)
    path = tmp_path / "pair.h5"
    with h5py.File(path, "w") as f:
        f["states"] = np.stack(states)
        f.attrs["dt"] = dt
    store = tmp_path / "store"
    base = ["train", "--data", path, "--steps", "3000", "--store", store, "-q", "--hamiltonian", "separable"]
    code, out, err = cli(*base, "--velocities")
    assert code == 0, err
    assert "velocities: H, the masses M and R are determined up to one common scale" in err
    model = load_model(Store(store), out.split()[-1])
    m1, m2 = np.asarray(model.mass)
    assert abs(m2 / m1 - 1.5) < 0.15, (m1, m2)
    header = json.loads(cli("store", "show", out.split()[-1], "--store", store)[1])
    assert header["config"]["velocities"] is True
    # Exit codes of bad requests: odd state dimension (3), a J from a file (2), a kind (2).
    odd = tmp_path / "odd.h5"
    with h5py.File(odd, "w") as f:
        f["states"] = np.zeros((1, 5, 3))
        f.attrs["dt"] = 0.1
    assert cli("train", "--data", odd, "--velocities", "--store", store)[0] == 3
    np.save(tmp_path / "J.npy", np.array([[0, 1, 0, 0], [-1, 0, 0, 0], [0, 0, 0, 1], [0, 0, -1, 0]], float))
    code, _, err = cli(
        "train", "--data", path, "--velocities", "--structure-file", tmp_path / "J.npy", "--store", store
    )
    assert code == 2
    assert "--velocities needs" in err
    code, _, err = cli(
        "train", "--data", path, "--velocities", "--structure-of", "spring-mass-damper", "--store", store
    )
    assert code == 2
    assert "--structure-of sets what --velocities would" in err


def test_simulate_writes_velocities_as_the_momenta_over_the_masses(cli, tmp_path):
    """The same seed with and without --velocities: every p divided by its part's mass exactly,
    the velocities recorded, and the composite's chain of two unequal masses too."""
    spec = ("-s", "spring-mass-damper:m=2.5,k=3,b=0.2", "-s", "pendulum:m=0.5,l=2")
    common = (*spec, "--coupling", tmp_path / "C.npy", "--trajectories", "3", "--steps", "20", "--seed", "4")
    assert cli("chain-coupling", "2", tmp_path / "C.npy")[0] == 0
    assert cli("simulate", tmp_path / "p.h5", *common)[0] == 0
    code, _, err = cli("simulate", tmp_path / "v.h5", *common, "--velocities")
    assert code == 0, err
    with h5py.File(tmp_path / "p.h5") as p, h5py.File(tmp_path / "v.h5") as v:
        momenta, velocities = h5.array(p, "states"), h5.array(v, "states")
        assert np.asarray(v.attrs["velocities"]).tolist() == [1, 3]
        assert "velocities" not in p.attrs
    np.testing.assert_array_equal(velocities[..., [0, 2]], momenta[..., [0, 2]])
    np.testing.assert_array_equal(velocities[..., 1], momenta[..., 1] * (1 / 2.5))
    np.testing.assert_array_equal(velocities[..., 3], momenta[..., 3] * (1 / (0.5 * 2.0**2)))


@pytest.mark.parametrize(
    ("args", "message", "expected"),
    [
        (("-s", "dc-motor"), "has no masses", 3),
        (("-s", "spring-mass-damper", "--trajectories", "0"), "trajectories", 2),  # an option out of range
    ],
)
def test_simulate_velocities_of_a_part_without_masses_is_refused(cli, tmp_path, args, message, expected):
    code, _, err = cli("simulate", tmp_path / "v.h5", *args, "--velocities")
    assert code == expected, err
    assert message in err
    assert len(err.strip().splitlines()) == 1
    assert not (tmp_path / "v.h5").exists()


PAIR_OF_MASSES = """[[part]]
name = "left"
spec = "spring-mass-damper:m=1,k=2"
known = true
[[part]]
name = "spring"
spec = "spring:k=1.5"
known = true
[[part]]
name = "right"
spec = "spring-mass-damper:m=1.5,k=3"
known = true
[[connect]]
a = "spring.dq"
b = "left.p"
gain = 1.0
[[connect]]
a = "spring.dq"
b = "right.p"
gain = -1.0
"""


def test_wired_velocities_are_named_and_the_bound_refuses_them(cli, tmp_path):
    (tmp_path / "pair.toml").write_text(PAIR_OF_MASSES)
    store = ("--store", tmp_path / "store")
    args = ("--spec", tmp_path / "pair.toml", "--trajectories", "2", "--steps", "10")
    code, _, err = cli("simulate", tmp_path / "v.h5", *args, "--velocities")
    assert code == 0, err
    with h5py.File(tmp_path / "v.h5") as f:
        assert json.loads(h5.text(f, "coordinates")) == ["left.dq", "left.v", "spring.dq", "right.dq", "right.v"]
    code, out, err = cli("compose", "--spec", tmp_path / "pair.toml", *store)
    assert code == 0, err
    code, _, err = cli("bound", out.split()[-1], "--data", tmp_path / "v.h5", *store)
    assert code == 3, err
    assert "velocities" in err

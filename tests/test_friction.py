"""Coulomb friction in R (`--friction coulomb`, docs/linkages.md#friction): R on each joint's
momentum gains diag(mu_i / sqrt(v_i^2 + delta_i^2)), mu_i >= 0 and delta_i learned; PSD by
construction, the power balance exact, stored models without it unchanged."""

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import rounding
from helpers.two_link import Arm, recording, write

from phctl.io.models import decode, encode_phnn, load_model
from phctl.io.store import Store
from phctl.models import PHNN, DissipationKind, MassKind, PHNNConfig, Units
from phctl.systems import parse_subsystem

UNITS = Units(center=(0.1, -0.2, 0.3, -0.4), scale=(1.0, 1.0, 3.0, 5.0), control_scale=(2.0, 0.5), time_scale=0.4,
              energy_scale=6.0)  # fmt: skip
FRICTION = np.array([0.3, -0.5])  # softplus^-1 of mu: 0.85, 0.47 (standardised)


def _model(mass: MassKind, units=None, dissipation: DissipationKind = "mlp", seed=0) -> PHNN:
    config = PHNNConfig(4, 2, width=8, velocities=True, mass=mass, periodic="0,1", friction="coulomb",
                        dissipation=dissipation, units=units)  # fmt: skip
    model = PHNN(config, key=jax.random.PRNGKey(seed))
    return eqx.tree_at(lambda m: m.friction_param, model, jnp.asarray(FRICTION, model.J.dtype))


@eqx.filter_jit
def _balance(model, x, u):
    """(dH/dt by autodiff of H along the vector field, -grad H^T R grad H + y^T u, the size of
    the products summed, R, M)."""
    h = jax.grad(model.hamiltonian)(x)
    f = model.vector_field(x, u)
    R = model.dissipation(x)
    y = model.input_matrix(x).T @ h
    scale = jnp.sum(jnp.abs(h * f)) + jnp.abs(h) @ jnp.abs(R) @ jnp.abs(h) + jnp.sum(jnp.abs(y * u))
    return jnp.dot(h, f), -h @ R @ h + jnp.dot(y, u), scale, R, model.mass_matrix(x)


@pytest.mark.parametrize(
    ("mass", "units", "dissipation"),
    [("diagonal", UNITS, "none"), pytest.param("constant", None, "none", marks=pytest.mark.slow),
     pytest.param("configuration", UNITS, "none", marks=pytest.mark.slow), ("configuration", UNITS, "mlp")],
)  # fmt: skip
def test_the_power_balance_holds_to_rounding_with_the_coulomb_term(x64, mass, units, dissipation):
    """dH/dt (by autodiff of H along the vector field) = -grad H^T R grad H + y^T u in float64 to
    rounding, and R PSD; without a learned R, R_p = M R' M on the momenta is exactly
    diag(mu / sqrt(v^2 + delta^2)) with the (mu, delta) the model reports."""
    rng = np.random.default_rng(0)
    x = jnp.asarray(rng.normal(size=(16, 4)) * np.array([1.0, 1.0, 0.5, 0.5]))
    x = x.at[0, 2:].set(0.0)  # at rest: the largest R
    u = jnp.asarray(rng.normal(size=(16, 2)))
    model = _model(mass, units, dissipation)
    dHdt, balance, scale, R, M = map(np.asarray, jax.vmap(lambda a, b: _balance(model, a, b))(x, u))
    assert np.all(np.abs(dHdt - balance) <= rounding(np.float64, 1.0, terms=12) * scale), dHdt - balance
    assert np.linalg.eigvalsh(R).min() >= -1e-12
    found = model.coulomb_friction()
    assert found is not None
    mu, delta = found
    assert mu.min() > 0.01  # the term is there
    assert delta.min() > 0
    if dissipation == "none":
        Rp = np.einsum("bij,bjk,bkl->bil", M, R[:, 2:, 2:], M)
        v = np.asarray(x[:, 2:])
        np.testing.assert_allclose(np.diagonal(Rp, axis1=1, axis2=2), mu / np.sqrt(v**2 + delta**2), rtol=1e-10)
        np.testing.assert_allclose(Rp[:, 0, 1], 0.0, atol=1e-9 * np.abs(Rp).max())
        np.testing.assert_array_equal(R[:, :2], 0.0)  # on the momenta only: dq/dt = v


def test_friction_is_left_out_of_stored_configs_and_its_models_are_a_newer_version(tmp_path):
    assert "friction" not in PHNNConfig(4, 2, velocities=True, mass="configuration").to_json()
    plain = PHNN(PHNNConfig(4, 2, velocities=True), key=jax.random.PRNGKey(0))
    assert plain.friction_param is None
    assert decode(encode_phnn(plain, {}))[0]["format_version"] == 1
    model = _model("constant", UNITS, "none")  # the cheapest program: the bytes are what is tested
    header = decode(blob := encode_phnn(model, {}))[0]
    assert (header["format_version"], header["config"]["friction"]) == (6, "coulomb")
    store = Store(tmp_path)
    loaded = load_model(store, store.put(blob))
    x, u = jnp.asarray([0.3, -0.2, 0.01, 0.1]), jnp.asarray([1.0, -2.0])
    field = eqx.filter_jit(lambda m: m.vector_field(x, u))
    np.testing.assert_array_equal(np.asarray(field(loaded)), np.asarray(field(model)))


def test_friction_needs_velocities():
    with pytest.raises(Exception, match="give velocities too"):
        PHNNConfig(4, 2, friction="coulomb")
    with pytest.raises(Exception, match="friction must be one of"):
        PHNNConfig(4, 2, velocities=True, friction="stribeck")  # type: ignore[arg-type]


def test_a_two_link_kind_with_coulomb_friction_trains_with_the_term():
    assert parse_subsystem("two-link-arm:mu1=0.2").training_form(velocities=True)["friction"] == "coulomb"
    assert parse_subsystem("acrobot:mu2=0.1").training_form(velocities=True)["friction"] == "coulomb"
    assert "friction" not in parse_subsystem("two-link-arm").training_form(velocities=True)  # mu = 0: as before
    assert "friction" not in parse_subsystem("two-link-arm:mu1=0.2").training_form()  # in momenta: no velocities


def test_cli_refuses_friction_without_velocities_in_one_line_and_writes_nothing(cli, tmp_path):
    states, controls, _ = recording(Arm(), 2, 10, 0.01, seed=0)
    data, store = write(tmp_path / "arm.h5", states, controls, 0.01), tmp_path / "store"
    for args, message in [
        (("--friction", "coulomb"), "give velocities too"),
        (("--velocities", "--friction", "dry"), "dry"),
    ]:
        code, _, err = cli("train", "--data", data, *args, "--steps", "5", "--width", "8", "--store", store, "-q")
        assert code == 2, err
        assert message in err
        assert len(err.strip().splitlines()) == 1
    assert not store.exists()


@pytest.mark.slow
def test_the_coulomb_term_learns_friction_that_grows_at_rest_on_an_arm_phctl_did_not_simulate(cli, tmp_path):
    """scipy's two-link arm with Coulomb torques (0.3, 0.2) over delta = 0.05 rad/s, 12-bit
    encoders and velocity noise 0.01: `train --friction coulomb` (known input map, so R is in
    the torques' units) learns a joint friction R_p that grows as |v| goes to 0 on the shoulder,
    which the learned R alone does not (benchmarks/README.md, "Coulomb friction in the learned R":
    0.44 at every v without the term; with it 2.5 at v = 0 against 0.44 at v = 1)."""
    arm, dt = Arm(mu1=0.3, mu2=0.2, delta=0.05), 0.01
    from helpers.two_link import Sensors

    x, u, _ = recording(arm, 16, 200, dt, seed=0, sensors=Sensors(velocity_noise=0.01))
    write(tmp_path / "f.h5", x, u, dt)
    store = tmp_path / "store"
    code, out, err = cli("train", "--data", tmp_path / "f.h5", "--velocities", "--mass", "configuration", "--periodic",
                         "0,1", "--input-map", "identity", "--dissipation-diagonal", "--friction", "coulomb",
                         "--steps", "200", "--store", store, "-q")  # fmt: skip
    assert code == 0, err
    model = load_model(Store(store), out.split()[-1])
    assert decode(Store(store).get(out.split()[-1]))[0]["config"]["friction"] == "coulomb"

    @eqx.filter_jit
    def joint_friction(x):
        M = model.mass_matrix(x)
        return jnp.diag(M @ model.dissipation(x)[2:, 2:] @ M)

    at_rest, moving = (np.asarray(joint_friction(jnp.asarray([0.0, 0.0, v, v], jnp.float32))) for v in (0.0, 1.0))
    assert at_rest[0] > 3 * moving[0], (at_rest, moving)
    found = model.coulomb_friction()
    assert found is not None
    assert 0.03 < found[0][0] < 1.0, found  # the shoulder's Coulomb torque, true 0.3

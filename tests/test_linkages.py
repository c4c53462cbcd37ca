"""Linkages: `--velocities --mass constant|configuration`, a full or configuration-dependent mass
M(q), the model port-Hamiltonian in (q, p), p = M(q) v, carried to the measured (q, v)
(docs/linkages.md); the two-link kinds; composition through T(x)."""

import dataclasses
import json

import equinox as eqx
import h5py
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import rounding
from helpers.two_link import Arm, Sensors, recording, write

from phctl.io.models import decode, encode_phnn, load_model
from phctl.io.store import Store
from phctl.models import PHNN, MassKind, PHNNConfig, UnitArrays, Units, canonical_structure
from phctl.simulation import simulate_system
from phctl.systems import AbstractPortHamiltonian, Composite, Spring, SpringMassDamper, TwoLinkArm, check_coupling

UNITS = Units(center=(0.1, -0.2, 0.3, 0.0), scale=(1.0, 1.0, 3.0, 5.0), control_scale=(2.0, 0.5), time_scale=0.4,
              energy_scale=6.0)  # fmt: skip


def _perturbed(model: PHNN, seed: int, size: float = 0.3) -> PHNN:
    """``model`` with every trainable float leaf moved at random: a model no training made."""
    leaves, tree = jax.tree_util.tree_flatten(model)
    rng = np.random.default_rng(seed)  # on the host: no program per leaf shape
    moved = [
        jnp.asarray(np.asarray(leaf) + size * rng.normal(size=leaf.shape), leaf.dtype)
        if isinstance(leaf, jax.Array) and jnp.issubdtype(leaf.dtype, jnp.floating) and leaf.ndim
        else leaf
        for leaf in leaves
    ]
    model = jax.tree_util.tree_unflatten(tree, moved)
    # The units are the data's, not parameters: put them back unmoved.
    return model if model.units is None else eqx.tree_at(lambda m: m.units, model, UnitArrays.of(UNITS))


def _linkage(mass: MassKind, seed: int = 0, units=None, **kw) -> PHNN:
    config = PHNNConfig(4, 2, width=8, velocities=True, mass=mass, periodic="0,1", units=units, **kw)
    return _perturbed(PHNN(config, key=jax.random.PRNGKey(seed)), seed + 1)


@pytest.mark.parametrize("mass", ["constant", "configuration"])
@pytest.mark.parametrize("units", [None, UNITS])
def test_the_mass_is_symmetric_positive_definite_by_construction(x64, mass, units):
    rng = np.random.default_rng(0)
    for seed in range(3):
        model = _perturbed(_linkage(mass, seed, units), seed + 10, size=2.0)  # far from M = I
        masses = np.asarray(eqx.filter_jit(jax.vmap(model.mass_matrix))(jnp.asarray(rng.normal(size=(50, 4)) * 3)))
        np.testing.assert_array_equal(masses, np.swapaxes(masses, 1, 2))
        assert np.linalg.eigvalsh(masses).min() > 0


def _to_velocities(model, z, v):
    """(q, p) -> (q, M(q)^-1 p), M at the positions of z (v only fills the state's other half)."""
    return jnp.concatenate([z[:2], jnp.linalg.solve(model.mass_matrix(jnp.concatenate([z[:2], v])), z[2:])])


@eqx.filter_jit
def _carried(model, x, u):
    """At one state: J', T J T^T (T by autodiff), T^T grad_x H, grad_(q, p) H, the efforts the
    model gives, f, (J' - R') h + G' u, R', the power balance's violation, grad_x H by autodiff
    and by the model, and |T| |J| |T|^T (the scale of T J T^T's rounding)."""
    v = x[2:]
    z = jnp.concatenate([x[:2], model.mass_matrix(x) @ v])
    T = jax.jacfwd(lambda w: _to_velocities(model, w, v))(z)
    J = model.structure(x)
    h = model.grad_hamiltonian(x)
    grad_z = jax.grad(lambda w: model.hamiltonian(_to_velocities(model, w, v)))(z)
    f, violation = model.vector_field_and_power_violation(x, u)
    R = model.dissipation(x)
    by_parts = (J - R) @ h + model.input_matrix(x) @ u
    return (
        J,
        T @ jnp.asarray(canonical_structure(4), x.dtype) @ T.T,
        T.T @ h,
        grad_z,
        model.efforts_to_canonical(x, h),
        f,
        by_parts,
        R,
        violation,
        jax.grad(model.hamiltonian)(x),
        h,
        jnp.abs(T) @ jnp.abs(jnp.asarray(canonical_structure(4), x.dtype)) @ jnp.abs(T).T,
    )


@pytest.mark.parametrize(
    ("units", "mass"),
    [
        (None, "configuration"),
        (UNITS, "constant"),
        # 4-8 s each on 2 cores: the two above cover both masses and both units (the default suite's budget)
        pytest.param(None, "constant", marks=pytest.mark.slow),
        pytest.param(UNITS, "configuration", marks=pytest.mark.slow),
    ],
)
def test_the_structure_is_the_canonical_one_carried_to_velocities(x64, mass, units):
    """J'(x) is exactly skew and equals T J T^T, T the Jacobian (by autodiff) of (q, p) -> (q, v);
    T^T grad_x H = grad_(q, p) H; dq/dt = v exactly; and the power balance holds to rounding."""
    model = _linkage(mass, 2, units)
    rng = np.random.default_rng(1)
    x, u = jnp.asarray(rng.normal(size=(8, 4))), jnp.asarray(rng.normal(size=(8, 2)))
    J, TJT, Th, grad_z, efforts, f, by_parts, R, violation, autodiff, h, scale = map(
        np.asarray, jax.vmap(lambda a, b: _carried(model, a, b))(x, u)
    )
    np.testing.assert_array_equal(J, -np.swapaxes(J, 1, 2))
    # T and J' both go through solves with M(q): their rounding grows with M's condition number.
    conditions = np.linalg.cond(np.asarray(jax.vmap(model.mass_matrix)(x)))
    assert np.all(np.abs(J - TJT) <= rounding(np.float64, 1.0, terms=4) * conditions[:, None, None] * scale)
    np.testing.assert_allclose(Th, grad_z, atol=1e-12)
    np.testing.assert_allclose(efforts, grad_z, atol=1e-12)
    np.testing.assert_allclose(h, autodiff, atol=1e-12)  # the analytic gradient is H's
    # Forces act on the momenta only: dq/dt = M^-1 (M v) = v to the rounding of a solve with M.
    bound = rounding(np.float64, 1.0, terms=2) * conditions * np.abs(np.asarray(x[:, 2:])).max(1)
    assert np.all(np.abs(f[:, :2] - np.asarray(x[:, 2:])).max(1) <= bound)
    np.testing.assert_allclose(f, by_parts, atol=1e-12)
    assert np.linalg.eigvalsh(R).min() > -1e-12
    y = np.einsum("bnm,bn->bm", np.asarray(jax.vmap(model.input_matrix)(x)), h)
    scale = np.sum(np.abs(h * f), axis=1) + np.sum(np.abs(y * np.asarray(u)), axis=1)
    assert np.all(violation <= rounding(np.float64, 1.0, terms=6) * scale), violation


class _InMomenta(AbstractPortHamiltonian):
    """A linkage PHNN written in (q, p) by hand: H(q, M(q)^-1 p), the canonical J, and R and G
    carried back through T^-1 (T by autodiff), composed by the ordinary rule."""

    model: PHNN
    state_dim: int = eqx.field(static=True, default=4)
    control_dim: int = eqx.field(static=True, default=2)

    def velocities(self, z):
        return jnp.concatenate([z[:2], jnp.linalg.solve(self.model.mass_matrix(z), z[2:])])

    def T(self, z):
        x = self.velocities(z)
        return jax.jacfwd(lambda w: jnp.concatenate([w[:2], jnp.linalg.solve(self.model.mass_matrix(w), w[2:])]))(
            jnp.concatenate([z[:2], self.model.mass_matrix(x) @ x[2:]])
        )

    def hamiltonian(self, z):
        return self.model.hamiltonian(self.velocities(z))

    def structure(self, z):
        return jnp.asarray(canonical_structure(4), z.dtype)

    def dissipation(self, z):
        Ti = jnp.linalg.inv(self.T(z))
        return Ti @ self.model.dissipation(self.velocities(z)) @ Ti.T

    def input_matrix(self, z):
        return jnp.linalg.solve(self.T(z), self.model.input_matrix(self.velocities(z)))


def _joined(linkage):
    """A linkage, a spring-mass-damper and a spring between the linkage's elbow and the mass."""
    C = np.zeros((7, 7))
    C[6, 3], C[3, 6] = 1.0, -1.0  # the spring stretches with the elbow's velocity...
    C[6, 5], C[5, 6] = -1.0, 1.0  # ... less the mass's
    check_coupling(C, (4, 2, 1))
    return Composite([linkage, SpringMassDamper(1.3, 2.0, 0.4), Spring(1.7)], C)


@pytest.mark.parametrize(
    "mass", [pytest.param("constant", marks=pytest.mark.slow), "configuration"]
)  # constant: 5 s, and the structure test above covers it
def test_a_linkage_composes_in_its_momenta_and_stays_passive(x64, mass):
    """Composite of a linkage, a momentum part and a known spring: its vector field in (q, v) is
    T_c times that of the same parts composed in (q, p) by hand (T_c = blockdiag(T, I, I)), and
    dH/dt - y.u <= 0 to rounding."""
    model = _linkage(mass, 4)
    composite, by_hand = _joined(model), _joined(_InMomenta(model))
    assert composite.transforms_coupling
    assert not by_hand.transforms_coupling

    @eqx.filter_jit
    def compare(x, u):
        z = x.at[2:4].set(model.mass_matrix(x[:4]) @ x[2:4])
        T = jax.scipy.linalg.block_diag(_InMomenta(model).T(z[:4]), jnp.eye(3, dtype=x.dtype))
        f, violation = composite.vector_field_and_power_violation(x, u)
        h, y = composite.grad_hamiltonian(x), composite.output(x)
        scale = jnp.sum(jnp.abs(h * f)) + jnp.sum(jnp.abs(y * u))  # what rounding moves (helpers.rounding)
        return f, T @ by_hand.vector_field(z, u), composite.structure(x), violation, scale

    rng = np.random.default_rng(2)
    x, u = jnp.asarray(rng.normal(size=(8, 7))), jnp.asarray(rng.normal(size=(8, 3)))
    f, expected, J, violation, scale = map(np.asarray, jax.vmap(compare)(x, u))
    np.testing.assert_allclose(f, expected, atol=1e-11)
    np.testing.assert_allclose(J, -np.swapaxes(J, 1, 2), atol=1e-15)
    assert np.all(violation <= rounding(np.float64, 1.0, terms=10) * scale), violation


def test_composites_of_ordinary_parts_do_not_transform():
    assert not _joined(SpringMassDamper(1.0, 1.0, 0.1)).transforms_coupling  # the old path, its bits


def test_the_two_link_kind_moves_as_the_textbook_arm(x64):
    """phctl's two-link-arm, simulated in (q, p) by its RK4 and written as velocities M(q)^-1 p,
    against the textbook equations in (q, dq/dt) integrated by scipy: with Coulomb friction too
    the error falls as RK4's h^4 (a sharp Coulomb turn, delta = 0.05, converges more slowly)."""
    arm = Arm(mu1=0.2, mu2=0.1, delta=0.5)  # a Coulomb turn RK4 resolves at this step
    part = TwoLinkArm(**{k: getattr(arm, k) for k in ("m1", "m2", "l1", "lc1", "lc2", "I1", "I2", "g")},
                      b1=arm.b1, b2=arm.b2, mu1=arm.mu1, mu2=arm.mu2, delta=arm.delta)  # fmt: skip
    rng = np.random.default_rng(3)
    x0 = np.array([0.4, -0.8, 1.0, -0.5])
    z0 = np.concatenate([x0[:2], arm.mass(x0[:2]) @ x0[2:]])
    u = rng.normal(size=(50, 2))
    errors = []
    for halvings in (0, 1):  # each torque held over 1, then 2 steps of half the length
        dt, held = 0.01 / 2**halvings, np.repeat(u, 2**halvings, axis=0)
        states = simulate_system(part, z0[None], held[None], dt).states[0]
        errors.append(np.abs(part.to_velocities(states) - arm.simulate(x0, held, dt)).max())
    assert errors[0] < 1e-4, errors
    assert errors[0] / errors[1] > 12, errors  # RK4's fourth order: 16
    np.testing.assert_allclose(np.asarray(part.mass_matrix(jnp.asarray(x0[:2]))), arm.mass(x0[:2]), rtol=1e-15)


def _mass_features(model: PHNN) -> tuple[int, int]:
    """M(q)'s network's (width, depth)."""
    assert model.mass_net is not None
    return model.mass_net.width_size, model.mass_net.depth


def test_stored_models_keep_their_form_and_linkages_are_a_newer_version(tmp_path):
    """Configs without a mass keep their JSON (so their hashes) and format version 1; a linkage
    is version 4, 7 with V's harmonics (every position an angle), 8 with M(q)'s network of a
    layer of features (128 by default), and loads back to the same vector field."""
    assert "mass" not in PHNNConfig(4, 2, velocities=True).to_json()
    assert "input_map" not in PHNNConfig(4, 2, velocities=True).to_json()
    one_angle = PHNNConfig(4, 2, width=8, velocities=True, mass="configuration", periodic="0")
    assert "potential_harmonics" not in one_angle.to_json()
    assert one_angle.mass_features == 128
    assert decode(encode_phnn(PHNN(one_angle, key=jax.random.PRNGKey(0)), {}))[0]["format_version"] == 8
    as_before = dataclasses.replace(one_angle, mass_features=0)  # the MLP, as stored before
    assert "mass_features" not in as_before.to_json()
    assert _mass_features(PHNN(as_before, key=jax.random.PRNGKey(0))) == (8, 2)
    assert decode(encode_phnn(PHNN(as_before, key=jax.random.PRNGKey(0)), {}))[0]["format_version"] == 4
    assert PHNNConfig(4, 2, velocities=True, mass="constant").mass_features == 0
    plain = PHNN(PHNNConfig(4, 2, velocities=True), key=jax.random.PRNGKey(0))
    assert plain.mass_param is None
    assert plain.mass_net is None
    assert decode(encode_phnn(plain, {}))[0]["format_version"] == 1
    model = _linkage("configuration", 5, input_map="identity")
    assert model.input_param is None
    assert model.input_net is None
    assert model.log_mass is None
    blob = encode_phnn(model, {})
    header = decode(blob)[0]
    assert header["format_version"] == 8
    assert header["config"]["potential_harmonics"] is True
    assert header["config"]["mass_features"] == 128
    assert _mass_features(model) == (128, 1)
    assert header["config"]["mass"] == "configuration"
    assert header["config"]["input_map"] == "2,3"
    store = Store(tmp_path)
    loaded = load_model(store, store.put(blob))
    x, u = jnp.asarray([0.3, -0.2, 0.5, 0.1]), jnp.asarray([1.0, -2.0])
    field = eqx.filter_jit(lambda m: m.vector_field(x, u))
    np.testing.assert_array_equal(np.asarray(field(loaded)), np.asarray(field(model)))
    # One stored before V's harmonics and M(q)'s features (its JSON without the fields) reads
    # back without them.
    before = _linkage("configuration", 5, input_map="identity", potential_harmonics=False, mass_features=0)
    assert not {"potential_harmonics", "mass_features"} & set(decode(encode_phnn(before, {}))[0]["config"])
    again = load_model(store, store.put(encode_phnn(before, {})))
    assert again.potential_weight is None
    assert _mass_features(again) == (8, 2)
    np.testing.assert_array_equal(np.asarray(field(again)), np.asarray(field(before)))


def test_a_known_input_map_is_a_force_on_each_joint(x64):
    """G = T E: with the input map, G's velocity rows are M(q)^-1 on the driven joints."""
    model = _linkage("configuration", 6, units=UNITS, input_map="3,2")  # input 1 drives joint 2
    x = jnp.asarray([0.3, -0.9, 0.5, 0.1])
    G, M = map(np.asarray, eqx.filter_jit(lambda m: (m.input_matrix(x), m.mass_matrix(x)))(model))
    Minv = np.linalg.inv(M)
    np.testing.assert_allclose(G[2:], Minv[:, [1, 0]], rtol=1e-12)
    np.testing.assert_array_equal(G[:2], 0.0)


@pytest.mark.parametrize(
    ("fields", "message"),
    [
        ({"mass": "configuration"}, "give velocities too"),
        ({"velocities": True, "mass": "inertia"}, "mass must be one of"),
        ({"velocities": True, "input_map": "0,1"}, "is not a velocity"),
        ({"input_map": "identity"}, "give velocities too"),
        ({"velocities": True, "mass": "configuration", "periodic": "0", "potential_harmonics": True}, "every position"),
        ({"velocities": True, "mass": "constant", "periodic": "0,1", "potential_harmonics": True}, "every position"),
        ({"velocities": True, "mass": "constant", "mass_features": 64}, "only velocities with mass configuration"),
        ({"mass_features": 64}, "only velocities with mass configuration"),
        ({"velocities": True, "mass": "configuration", "mass_features": -1}, "mass_features must be >= 0"),
    ],
)
def test_bad_mass_forms_are_refused(fields, message):
    with pytest.raises(Exception, match=message):
        PHNNConfig(4, 2, **fields)


@pytest.mark.slow
def test_cli_simulates_trains_and_rolls_out_a_two_link_arm(cli, tmp_path):
    """simulate --velocities writes angles and joint velocities; train --structure-of two-link-arm
    learns from them with a configuration mass and the known input map, which it picks itself;
    rollout predicts angles and velocities (about a minute: slow)."""
    data, store = tmp_path / "arm.h5", tmp_path / "store"
    common = ("--trajectories", "4", "--steps", "40", "--control", "sine", "--velocities")
    code, _, err = cli("simulate", data, "-s", "two-link-arm:m2=0.6,mu1=0.1", *common)
    assert code == 0, err
    with h5py.File(data) as f:
        assert np.asarray(f.attrs["velocities"]).tolist() == [2, 3]
    small = ("--steps", "10", "--width", "8", "--store", store, "-q")
    code, out, err = cli("train", "--data", data, "--structure-of", "two-link-arm", *small, "--name", "arm")
    assert code == 0, err
    config = json.loads(cli("store", "show", "arm", "--store", store)[1])["config"]
    assert (config["velocities"], config["mass"], config["input_map"], config["periodic"]) == (
        True,
        "configuration",
        "2,3",
        "0,1",
    )
    code, out, err = cli("rollout", "arm", "--data", data, "--store", store, "--json", "--out", tmp_path / "p.h5")
    assert code == 0, err
    assert np.isfinite(json.loads(out)["one_step_error"])
    with h5py.File(tmp_path / "p.h5") as f:
        assert np.isfinite(np.asarray(f["states"])).all()


def test_cli_refuses_bad_mass_requests_in_one_line_and_writes_nothing(cli, tmp_path):
    """--mass without --velocities, an unknown --mass, an input map off the velocities, V's
    harmonics on a position that is not an angle, an odd state, a J from a file: one line each,
    with its exit code, and no store."""
    arm = Arm()
    states, controls, _ = recording(arm, 2, 10, 0.01, seed=0)
    data, store = write(tmp_path / "arm.h5", states, controls, 0.01), tmp_path / "store"
    small = ("--steps", "10", "--width", "8", "--store", store, "-q")
    for args, expected, message in [
        (("--mass", "configuration"), 2, "give velocities too"),
        (("--mass", "diagonal"), 2, "give velocities too"),
        (("--velocities", "--mass", "inertia"), 2, "inertia"),
        (("--velocities", "--mass", "configuration", "--input-map", "5,2"), 3, "not a velocity"),
        (("--velocities", "--mass", "configuration", "--hamiltonian", "separable"), 2, "does not apply with --mass"),
        (("--velocities", "--mass", "constant", "--input-on", "all"), 2, "does not apply with --mass"),
        (
            ("--velocities", "--mass", "configuration", "--periodic", "0", "--potential-harmonics"),
            2,
            "--potential-harmonics needs mass configuration with every position among the --periodic",
        ),
        (
            ("--velocities", "--mass", "constant", "--mass-features", "64"),
            2,
            "only --velocities with --mass configuration",
        ),
        (("--velocities", "--mass", "configuration", "--mass-features", "-1"), 2, "--mass-features must be >= 0"),
    ]:
        code, _, err = cli("train", "--data", data, *args, *small)
        assert code == expected, err
        assert message in err
        assert len(err.strip().splitlines()) == 1
    odd = tmp_path / "odd.h5"
    with h5py.File(odd, "w") as f:
        f["states"] = np.zeros((1, 5, 3))
        f.attrs["dt"] = 0.1
    code, _, err = cli("train", "--data", odd, "--velocities", "--mass", "configuration", *small)
    assert code == 3
    assert len(err.strip().splitlines()) == 1
    np.save(tmp_path / "J.npy", canonical_structure(4))
    code, _, err = cli("train", "--data", data, "--velocities", "--mass", "configuration", "--structure-file",
                       tmp_path / "J.npy", *small)  # fmt: skip
    assert code == 2
    assert "--velocities needs" in err
    assert not store.exists()  # nothing written


@pytest.mark.slow
def test_a_learned_mass_beats_the_diagonal_one_on_an_arm_phctl_did_not_simulate(cli, tmp_path):
    """scipy's two-link arm (parameters unlike the kind's defaults), angles rounded by a 12-bit
    encoder and velocities with noise: --mass configuration with the known input map predicts
    the angles over 0.5 s windows of held-out runs clearly better than --mass diagonal
    (benchmarks/linkages.py: 0.16 against 0.45 rad)."""
    arm, dt = Arm(), 0.01
    x, u, _ = recording(arm, 16, 200, dt, seed=0, sensors=Sensors(velocity_noise=0.01))
    xt, ut, true = recording(arm, 4, 150, dt, seed=1, sensors=Sensors(velocity_noise=0.01))
    write(tmp_path / "train.h5", x, u, dt)
    store = tmp_path / "store"
    errors = {}
    for mass, known in (("diagonal", ()), ("configuration", ("--input-map", "identity"))):
        code, out, err = cli("train", "--data", tmp_path / "train.h5", "--velocities", "--mass", mass, "--periodic",
                             "0,1", *known, "--steps", "3000", "--store", store, "-q", "--name", mass)  # fmt: skip
        assert code == 0, err
        model = load_model(Store(store), out.split()[-1])
        errors[mass] = _window_rms(model, true, ut, dt, 50)
    assert errors["configuration"] < 0.5 * errors["diagonal"], errors


def _window_rms(model, true, u, dt, window):
    from phctl.metrics import predict_trajectories

    errors = []
    for start in range(0, true.shape[1] - window - 1, window // 2):
        x0 = jnp.asarray(true[:, start], jnp.float32)
        pred = np.asarray(predict_trajectories(model, x0, jnp.asarray(u[:, start : start + window], jnp.float32), dt))
        errors.append(np.sqrt(np.mean((pred[:, 1:, :2] - true[:, start + 1 : start + window + 1, :2]) ** 2)))
    return float(np.mean(errors))


def test_fit_coupling_refuses_a_part_with_a_full_mass(tmp_path):
    """Its least squares is linear in C h; a linkage couples through T C T^T h: exit 3, not a wrong C."""
    from phctl import workflows
    from phctl.errors import InvalidInputError

    store = Store(tmp_path / "store")
    linkage = store.put(encode_phnn(_linkage("constant", 7), {}))
    mass = store.put(encode_phnn(PHNN(PHNNConfig(2, 1), key=jax.random.PRNGKey(0)), {}))
    data = tmp_path / "c.h5"
    with h5py.File(data, "w") as f:
        f["states"], f["controls"] = np.zeros((1, 5, 6)), np.zeros((1, 4, 3))
        f.attrs["dt"] = 0.1
    with pytest.raises(InvalidInputError, match="fit-coupling cannot fit C"):
        workflows.fit_coupling([linkage, mass], data, store=tmp_path / "store")


@pytest.mark.slow  # its programs: 20-120 s on 2 busy cores
def test_the_start_recovers_a_pendulums_mass_and_potential_in_its_angle(cli, tmp_path):
    """scipy's pendulum (m 0.3, l 0.5, b 0.02: tests/helpers/assemblies.py) in its angle and angular
    velocity under a sine torque, trained --velocities --mass constant --input-map identity
    --periodic 0 for 100 steps: the quadratic part's chord term l^2 (1 - cos theta) holds the
    pendulum's potential, so the linear start gives back m l^2 and V(pi) - V(0) = 2 m g l (both
    measured to 1e-6 relative; without the chord the start had no term in an angle, and the
    trained one-step share was 0.37 after 2,000 steps)."""
    from helpers.assemblies import MotorShaftArm, arm_data
    from helpers.reference_systems import write_h5

    arm = MotorShaftArm()
    states, controls = arm_data(arm, 8, 150, 0.02, 1)
    states[..., 1] /= arm.m * arm.l**2
    write_h5(tmp_path / "pendulum.h5", states, controls, 0.02)
    store = tmp_path / "store"
    code, out, err = cli("train", "--data", tmp_path / "pendulum.h5", "--velocities", "--mass", "constant",
                         "--input-map", "identity", "--periodic", "0", "--steps", "100", "--width", "8",
                         "--store", store, "-q")  # fmt: skip
    assert code == 0, err
    model = load_model(Store(store), out.split()[-1])
    assert float(model.mass_matrix(jnp.zeros(2))[0, 0]) == pytest.approx(arm.m * arm.l**2, rel=1e-3)
    rise = model.hamiltonian(jnp.asarray([np.pi, 0.0])) - model.hamiltonian(jnp.zeros(2))
    assert float(rise) == pytest.approx(2 * arm.m * arm.g * arm.l, rel=1e-3)


# An arm unlike the kind's defaults and the benchmark's, and units unlike any data's
# (angles keep center 0 and scale 1): the start's scalings are exercised, not cancelled.
_ARM = Arm(m1=1.1, m2=0.9, l1=0.7, lc1=0.3, lc2=0.4, I1=0.05, I2=0.04, b1=0.1, b2=0.06)
_START_UNITS = Units(center=(0.0, 0.0, 0.1, -0.2), scale=(1.0, 1.0, 2.0, 3.0), control_scale=(1.5, 0.7),
                     time_scale=0.3, energy_scale=4.0)  # fmt: skip


def _shape_error(model: PHNN, arm: Arm, q: np.ndarray) -> tuple[float, float]:
    """(the least-squares scale c of the learned M against the true one, max over the
    configurations q of |c M - M_true|_F / |M_true|_F)."""
    xs = jnp.asarray(np.concatenate([q, np.zeros_like(q)], 1))
    learned, true = np.asarray(eqx.filter_jit(jax.vmap(model.mass_matrix))(xs), np.float64), arm.mass(q)
    c = float(np.sum(learned * true) / np.sum(learned * learned))
    return c, float(np.max(np.linalg.norm(c * learned - true, axis=(1, 2)) / np.linalg.norm(true, axis=(1, 2))))


@pytest.mark.slow  # 20 s under load: the start's programs in float64; the default suite's budget
def test_the_linkage_start_recovers_the_mass_of_an_arm_phctl_did_not_simulate(x64):
    """The start's inverse dynamics (phctl.training.linkage_start) on scipy's arm, 12-bit
    encoder angles and velocities with noise 0.01: M(q) within 5% of the true one up to the
    common scale at every visited configuration, with the input map learned and known (1.1%
    and 0.7%), and with the known input map the scale itself within 1% (0.2%; 1.9% from the
    integrated equations alone, before their simulation error was fitted)."""
    from phctl.training import init_model, linkage_start, make_windows

    dt, N, T = 0.01, 4, 100
    x, u, _ = recording(_ARM, N, T, dt, seed=3, sensors=Sensors(velocity_noise=0.01))
    windows = make_windows(jnp.asarray(x), jnp.asarray(u), np.full((N, T), dt), None, 16)
    for input_map in ("", "identity"):
        config = PHNNConfig(4, 2, velocities=True, mass="configuration", periodic="0,1", input_map=input_map,
                            units=_START_UNITS)  # fmt: skip
        model = linkage_start(init_model(config, 0), windows)
        assert model is not None
        c, error = _shape_error(model, _ARM, x[..., :2].reshape(-1, 2))
        assert error < 0.05, (input_map, error)
        if input_map:
            assert abs(c - 1.0) < 0.01, c


@pytest.mark.slow  # the start's programs in float64, 15 s: the default suite's budget
def test_the_start_puts_the_arms_gravity_into_the_potential(x64):
    """With exact velocities (the angles still the encoder's) the basis holds the arm's V(q)
    exactly, so what the start's model makes of it is what it loses: the accelerations of
    gravity alone (v = 0, no torque; the common scale cancels in them) at the visited
    configurations. With V's harmonics (the default where every position is an angle) V goes
    in exactly and M(q)^-1's fit is what is left; with V's network alone, every layer fitted to
    the basis's V, within 1% (2.0% with its last layer alone, as the start first did)."""
    from phctl.training import init_model, linkage_start, make_windows

    dt, N, T = 0.01, 4, 100
    x, u, _ = recording(_ARM, N, T, dt, seed=3, sensors=Sensors(velocity_noise=0.0))
    windows = make_windows(jnp.asarray(x), jnp.asarray(u), np.full((N, T), dt), None, 16)
    q = x[..., :2].reshape(-1, 2)
    true = np.stack([_ARM.acceleration(a, np.zeros(2), np.zeros(2)) for a in q])
    states = jnp.asarray(np.concatenate([q, np.zeros_like(q)], 1))
    errors = {}
    for harmonics in (True, False):
        config = PHNNConfig(4, 2, velocities=True, mass="configuration", periodic="0,1", units=_START_UNITS,
                            potential_harmonics=None if harmonics else False)  # fmt: skip
        assert config.potential_harmonics is harmonics
        model = linkage_start(init_model(config, 0), windows)
        assert model is not None
        learned = np.asarray(eqx.filter_jit(jax.vmap(model.vector_field))(states, jnp.zeros((len(q), 2))))[:, 2:]
        errors[harmonics] = np.sqrt(np.mean(np.sum((learned - true) ** 2, 1)) / np.mean(np.sum(true**2, 1)))
    assert errors[False] < 0.01, errors
    assert errors[True] < 0.004, errors  # 0.0017 (0.0066 with the network alone)


@pytest.mark.slow  # the start's programs and Levenberg-Marquardt's in float64: the default suite's budget
def test_an_unforced_linkage_of_angles_takes_the_inverse_dynamics_start(x64):
    """scipy's arm swinging freely (no torques, no inputs in the data), encoder angles and
    velocities with noise 0.01: with every position an angle (V's harmonics, the default),
    linear_start takes the inverse-dynamics start on unforced data too, and its M(q) is the true
    one in shape within 5% (1.1%; the scale is free without inputs); without the harmonics the
    constants' start runs, whose M is constant and so off the arm's by more than 5% (8.3%)."""
    from phctl.training import init_model, linear_start, make_windows

    dt, N, T = 0.01, 4, 100
    x, _, _ = recording(_ARM, N, T, dt, seed=3, amplitude=0.0, sensors=Sensors(velocity_noise=0.01))
    u = np.zeros((N, T, 0))
    windows = make_windows(jnp.asarray(x), jnp.asarray(u), np.full((N, T), dt), None, 16)
    q = x[..., :2].reshape(-1, 2)
    errors = {}
    for harmonics in (None, False):
        units = dataclasses.replace(_START_UNITS, control_scale=())
        config = PHNNConfig(4, 0, velocities=True, mass="configuration", periodic="0,1", units=units,
                            potential_harmonics=harmonics)  # fmt: skip
        errors[harmonics] = _shape_error(linear_start(init_model(config, 0), windows), _ARM, q)[1]
    assert errors[None] < 0.05, errors
    assert errors[False] > 0.05, errors


@pytest.mark.slow  # the start's programs and Levenberg-Marquardt's in float64: the default suite's budget
def test_a_constant_mass_keeps_whichever_start_rolls_out_better(x64):
    """On scipy's arm (driven, encoder angles, noisy velocities) a constant mass cannot hold M(q):
    the inverse-dynamics start fits it worse over the windows than Levenberg-Marquardt over the
    constants, and linear_start keeps the better of the two; a configuration-dependent mass
    keeps the inverse-dynamics start itself."""
    from phctl.training import init_model, linear_start, linkage_start, make_windows, multi_step_loss

    dt, N, T = 0.01, 4, 100
    x, u, _ = recording(_ARM, N, T, dt, seed=3, sensors=Sensors(velocity_noise=0.01))
    windows = make_windows(jnp.asarray(x), jnp.asarray(u), np.full((N, T), dt), None, 16)
    batch = windows.draw(jnp.arange(windows.count))

    def loss(model):
        return float(eqx.filter_jit(multi_step_loss)(model, *batch))

    for mass in ("constant", "configuration"):
        model = init_model(PHNNConfig(4, 2, velocities=True, mass=mass, periodic="0,1", units=_START_UNITS), 0)
        inverse_dynamics = linkage_start(model, windows)
        assert inverse_dynamics is not None
        kept = linear_start(model, windows)
        if mass == "constant":
            assert loss(kept) < 0.9 * loss(inverse_dynamics), (loss(kept), loss(inverse_dynamics))
        else:
            assert loss(kept) == loss(inverse_dynamics)


def _measured_window_rms(predict, measured, u, window):
    """RMS of the angles over windows of ``window`` steps of held-out runs, from the measured
    state, against the measured angles (the noise the data have, for a model and the truth alike)."""
    errors = []
    for start in range(0, measured.shape[1] - window - 1, window // 2):
        pred = predict(measured[:, start], u[:, start : start + window])
        errors.append(np.mean((pred[:, 1:, :2] - measured[:, start + 1 : start + window + 1, :2]) ** 2))
    return float(np.sqrt(np.mean(errors)))


@pytest.mark.slow
def test_a_learned_mass_is_the_true_one_in_shape_and_predicts_as_the_true_model(cli, tmp_path):
    """train --velocities --mass configuration (the input map learned) on scipy's arm, encoder
    angles and velocities with noise: the learned M(q), up to the common scale, within 2% of
    the true one at every visited configuration (the issue's 5%; it reaches 0.54%, 2.3% with
    the MLP of before the 128 features), and rollouts over 0.5 s windows of held-out runs, from
    the measured states and against the measured angles, within the issue's 1.5 times the true
    model's (it reaches 0.89: 1.83 with the MLP, 7.0 before V's harmonics and V's fits). About
    a minute and a half on an idle machine: slow."""
    from phctl.metrics import predict_trajectories

    dt, sensors = 0.01, Sensors(velocity_noise=0.01)
    x, u, _ = recording(_ARM, 8, 150, dt, seed=4, sensors=sensors)
    xt, ut, _ = recording(_ARM, 3, 120, dt, seed=5, sensors=sensors)
    store = tmp_path / "store"
    code, out, err = cli("train", "--data", write(tmp_path / "train.h5", x, u, dt), "--velocities", "--mass",
                         "configuration", "--periodic", "0,1", "--steps", "300", "--store", store, "-q")  # fmt: skip
    assert code == 0, err
    model = load_model(Store(store), out.split()[-1])
    _, error = _shape_error(model, _ARM, x[..., :2].reshape(-1, 2))
    assert error < 0.02, error

    def learned(x0, controls):
        return np.asarray(
            predict_trajectories(model, jnp.asarray(x0, jnp.float32), jnp.asarray(controls, jnp.float32), dt)
        )

    def true(x0, controls):
        return np.stack([_ARM.simulate(a, c, dt) for a, c in zip(x0, controls)])

    # The truth's own error is the velocities' noise alone; over twelve held-out runs and five
    # network seeds the median is 1.02 (benchmarks/README.md, "M(q)'s features").
    ratio = _measured_window_rms(learned, xt, ut, 50) / _measured_window_rms(true, xt, ut, 50)
    assert ratio < 1.5, ratio

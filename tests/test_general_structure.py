"""`--structure general`: J(x) = S(x) - S(x)^T learned and R(x) = L(x) L(x)^T on all coordinates,
for parts without (q, p) pairs (tanks, thermal and chemical parts), any state dimension
(docs/general.md). Exact identities in float64; accuracy on tanks integrated by scipy
(tests/helpers/tanks.py), trained and rolled out through the CLI."""

import json

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import h5, power_rounding, power_violation, spread_units
from helpers.tanks import cascade_field, tank_field, write_tanks

from phctl.errors import UsageError
from phctl.models import PHNN, PHNNConfig, free_directions, patterns
from phctl.systems import Composite, SpringMassDamper, check_coupling
from phctl.training import init_model, make_windows


def _random_biases(model: PHNN, seed: int) -> PHNN:
    """The networks' last biases drawn at order one (a fresh model's are small), so that J, R and
    H are far from zero."""
    rng = np.random.default_rng(seed)

    def where(m: PHNN) -> list:
        nets = (m.structure_net, m.dissipation_net, m.hamiltonian_net)
        return [net.layers[-1].bias for net in nets if net is not None]

    return eqx.tree_at(where, model, [jnp.asarray(rng.normal(size=b.shape)) for b in where(model)])


@eqx.filter_jit
def _structure_and_dissipation(model, xs):
    return jax.vmap(model.structure)(xs), jax.vmap(model.dissipation)(xs)


@eqx.filter_jit
def _energies(model, xs):
    return jax.vmap(model.hamiltonian)(xs)


@pytest.mark.parametrize("n", [1, 2, 3])
def test_j_is_skew_r_psd_and_the_model_passive_exactly(x64, n):
    config = PHNNConfig(n, 1, structure="general", units=spread_units(n))
    assert config.dissipation_on == "all"  # the default for a general J
    model = _random_biases(PHNN(config, key=jax.random.PRNGKey(n)), n)
    assert (model.structure_net is None) == (n == 1)
    rng = np.random.default_rng(0)
    xs = jnp.asarray(np.asarray(config.units.center) + 30.0 * rng.normal(size=(64, n)))  # pyright: ignore[reportOptionalMemberAccess]
    us = jnp.asarray(rng.normal(scale=20.0, size=(64, 1)))
    J, R = (np.asarray(a) for a in _structure_and_dissipation(model, xs))
    np.testing.assert_array_equal(J + np.swapaxes(J, 1, 2), 0.0)  # skew, exactly
    if n > 1:
        assert np.abs(J).max() > 1e-3  # and not by being zero
        assert np.ptp(J, axis=0).max() > 0  # J depends on x
    # R = L L^T: symmetric up to the matrix product's rounding, and PSD.
    np.testing.assert_allclose(R, np.swapaxes(R, 1, 2), rtol=1e-14, atol=1e-14 * np.abs(R).max())
    assert np.linalg.eigvalsh(R).min() >= -1e-12
    for x, u in zip(xs[:8], us[:8]):
        assert power_violation(model, x, u) <= power_rounding(model, x, u)


def test_the_energy_is_bounded_below_at_huge_states(x64):
    """H = energy_scale (a tanh network + a PSD quadratic): at |x| of 1e12 no lower than the
    network's bound, energy_scale (|w| . 1 + |b|) of its last layer."""
    units = spread_units(3)
    model = _random_biases(PHNN(PHNNConfig(3, 1, structure="general", units=units), key=jax.random.PRNGKey(1)), 2)
    model = eqx.tree_at(lambda m: m.quadratic_factor, model, jnp.zeros((3, 3)))  # Q = 0: the network alone
    last = model.hamiltonian_net.layers[-1]
    bound = -units.energy_scale * (np.abs(np.asarray(last.weight)).sum() + np.abs(np.asarray(last.bias)).sum())
    directions = np.random.default_rng(3).normal(size=(200, 3))
    for size in (1e3, 1e8, 1e12):
        H = np.asarray(_energies(model, jnp.asarray(size * directions)))
        assert np.isfinite(H).all()
        assert H.min() >= bound


@pytest.mark.parametrize(
    ("change", "flag"),
    [
        ({"velocities": True}, "velocities"),
        ({"hamiltonian": "separable"}, "hamiltonian"),
        ({"activation": "relu"}, "activation"),
        ({"depth": 0}, "depth"),
        ({"dissipation_on": "momenta"}, "dissipation_on"),
        ({"input_on": "momenta"}, "input_on"),
    ],
)
def test_a_general_structure_refuses_what_needs_pairs_or_an_unbounded_energy(change, flag):
    with pytest.raises(UsageError) as raised:
        PHNNConfig(4, 1, structure="general", **change)
    assert flag in raised.value.params


def test_configs_and_stored_bytes_of_other_structures_are_unchanged():
    """A general config says so in its JSON; the others carry nothing new (their hashes stay)."""
    assert PHNNConfig(3, 1, structure="general").to_json()["structure"] == "general"
    for structure in ("canonical", "interleaved"):
        config = PHNNConfig(2, 1, structure=structure)
        assert set(config.to_json()) == {
            "state_dim",
            "control_dim",
            "width",
            "depth",
            "activation",
            "dissipation",
            "input",
            "structure",
            "hamiltonian",
            "dissipation_on",
            "dissipation_diagonal",
            "input_on",
            "quadratic",
        }
        assert PHNN(config, key=jax.random.PRNGKey(0)).structure_net is None


def test_the_identifiability_check_counts_a_learned_j():
    """With J learned and R on all coordinates every D_Q is matched by some (D_J, D_R): n(n+1)/2
    free directions, where the same (J, R, Q) with J known leave fewer."""
    rng = np.random.default_rng(0)
    for n in (1, 2, 3):
        B = rng.normal(size=(n, n))
        J, R, Q = B - B.T, B @ B.T + np.eye(n), np.eye(n) + 0.1 * (B + B.T)
        r, q = patterns(PHNNConfig(n, 1, structure="general"))
        learned = free_directions(J, R, Q, r, q, learned_structure=n)
        assert learned.free_directions == n * (n + 1) // 2
        assert free_directions(J, R, Q, r, q).free_directions < learned.free_directions or n == 1


@pytest.mark.slow  # 37 s wall on 2 shared cores (load 7), most of it compiling the fit
def test_the_linear_start_fits_a_constant_skew_j(x64):
    """On noise-free data of a linear 3-state system (J - R) Q x + G u with a non-canonical J
    (scipy's matrix exponential), the linear start alone gives the true vector field's Jacobian
    to 1e-5 relative, before any Adam step: it fits the constant skew J with R and Q."""
    import scipy.linalg

    rng = np.random.default_rng(1)
    J = np.array([[0.0, 0.8, -0.3], [-0.8, 0.0, 0.5], [0.3, -0.5, 0.0]])
    L = np.array([[0.6, 0.0, 0.0], [0.2, 0.4, 0.0], [0.0, 0.1, 0.3]])
    Q = np.diag([1.0, 2.0, 0.5])
    A, G = (J - L @ L.T) @ Q, np.array([[1.0], [0.0], [0.5]])
    dt, T, N = 0.1, 60, 4
    step = scipy.linalg.expm(np.block([[A, G], [np.zeros((1, 4))]]) * dt)  # exact under a held input
    u = rng.uniform(-1, 1, (N, T - 1, 1))
    states = np.zeros((N, T, 3))
    states[:, 0] = rng.uniform(-2, 2, (N, 3))
    for k in range(T - 1):
        states[:, k + 1] = states[:, k] @ step[:3, :3].T + u[:, k] @ step[:3, 3:].T
    windows = make_windows(states, u, np.full((N, T - 1), dt), None, 16, stride=4)
    config = PHNNConfig(3, 1, structure="general", dissipation="constant")
    started = init_model(config, 0, data=windows)
    plain = init_model(config, 0)
    errors = []
    for model in (started, plain):
        jac = np.asarray(jax.jacfwd(lambda y, m=model: m.vector_field(y, jnp.zeros(1)))(jnp.zeros(3)))
        errors.append(np.abs(jac - A).max() / np.abs(A).max())
    assert errors[0] < 1e-5, errors  # 2e-6 measured
    assert errors[1] > 0.1, errors  # where the networks start without it
    np.testing.assert_allclose(np.asarray(started.input_matrix(jnp.zeros(3))), G, atol=1e-5)


def test_a_general_part_composes_skew_and_passive(x64):
    """A general part of 3 states and a spring-mass-damper joined by C: the composite's J is
    skew exactly (its blocks and C), and it is passive."""
    part = _random_biases(PHNN(PHNNConfig(3, 1, structure="general"), key=jax.random.PRNGKey(4)), 5)
    C = np.zeros((5, 5))
    C[2, 4], C[4, 2], C[0, 3], C[3, 0] = 0.7, -0.7, -0.2, 0.2
    check_coupling(C, (3, 2))
    composite = Composite([part, SpringMassDamper(1.0, 1.2, 0.5)], C)
    rng = np.random.default_rng(6)
    for _ in range(10):
        x, u = jnp.asarray(rng.normal(size=5)), jnp.asarray(rng.normal(size=2))
        Jc = np.asarray(composite.structure(x))
        np.testing.assert_array_equal(Jc + Jc.T, 0.0)
        np.testing.assert_array_equal(Jc[:3, :3], np.asarray(part.structure(x[:3])))  # the part's own J(x)
        assert power_violation(composite, x, u) <= power_rounding(composite, x, u)


@pytest.fixture(scope="module")
def tanks(tmp_path_factory):
    """A single tank and a cascade of two (both levels measured): one long noisy training record
    (1024 samples, 2 s, sensor noise 0.2 cm) and a validation record driven by another pump
    signal, each with its noise-free levels."""
    d = tmp_path_factory.mktemp("tanks")
    for name, field, n, seed in (("one", tank_field, 1, 0), ("two", cascade_field, 2, 2)):
        write_tanks(d / f"{name}.h5", field, n, samples=1024, dt=2.0, seed=seed, noise=0.2)
        write_tanks(d / f"{name}_val.h5", field, n, samples=512, dt=2.0, seed=seed + 10, noise=0.2)
    return d


def _rollout(cli, ref, data, store) -> dict:
    code, out, err = cli("rollout", ref, "--data", data, "--store", store, "--against", "clean", "--json")
    assert code == 0, err
    return json.loads(out.splitlines()[-1])


@pytest.mark.slow
def test_cli_trains_a_single_tank_stores_and_rolls_it_out(cli, tanks, tmp_path):
    """The one-column recording a canonical J refuses trains with --structure general; the stored
    model round-trips (same hash, same predictions), store show names its J, and it follows a
    validation record of another pump signal."""
    from phctl.io.models import encode_phnn, load_model, read_header
    from phctl.io.store import Store

    store = tmp_path / "store"
    code, _, err = cli("train", "--data", tanks / "one.h5", "--steps", "300", "--store", store)
    assert code == 3
    assert "--structure general" in err  # the refusal says what to do
    code, out, err = cli(
        "train", "--data", tanks / "one.h5", "--structure", "general", "--steps", "300", "--store", store, "--name", "t"
    )
    assert code == 0, err
    digest = out.split()[-1]
    metrics = _rollout(cli, "t", tanks / "one_val.h5", store)
    assert metrics["rollout_error"] < 0.6, metrics  # cm, levels of 2-50 cm; 0.42 measured
    assert metrics["rollout_share"] < 0.07, metrics
    assert metrics["max_power_violation"] <= 1e-3 * metrics["mean_state_norm"] ** 2
    st = Store(store)
    model = load_model(st, digest)
    assert model.config.structure == "general"
    header = read_header(st, digest)
    assert header["config"]["structure"] == "general"
    assert header["config"]["dissipation_on"] == "all"
    assert header["format_version"] == 5  # an older phctl says "upgrade", not "damaged"
    again = encode_phnn(model, header["provenance"])
    assert st.put(again) == digest  # the same bytes, the same hash
    code, out, err = cli("store", "show", "t", "--store", store)
    assert code == 0
    assert json.loads(out)["config"]["structure"] == "general"
    assert "J: general" in err


@pytest.mark.parametrize(
    ("flags", "named"),
    [
        (("--velocities",), "--velocities"),
        (("--hamiltonian", "separable"), "--hamiltonian"),
        (("--structure-file", "J.npy"), "--structure-file"),
        (("--activation", "relu"), "--activation"),
        (("--dissipation-on", "momenta"), "--dissipation-on"),
        (("--structure-of", "spring-mass-damper"), "--structure-of"),
    ],
)
def test_cli_refuses_contradictions_in_one_line_and_writes_nothing(cli, tanks, tmp_path, monkeypatch, flags, named):
    monkeypatch.chdir(tmp_path)
    np.save(tmp_path / "J.npy", np.zeros((2, 2)))
    store = tmp_path / "store"
    code, out, err = cli("train", "--data", tanks / "two.h5", "--structure", "general", *flags, "--store", store)
    assert code == 2, err
    assert out == ""
    assert len(err.strip().splitlines()) == 1
    assert named in err
    assert not (store / "objects").exists() or not any((store / "objects").rglob("*"))


@pytest.mark.slow
def test_cli_learns_two_cascaded_tanks_and_composes_them(cli, tanks, tmp_path):
    """Two cascaded tanks, both levels measured (2 states, no (q, p) pairs): trained through the
    CLI, the model follows the validation record of another pump signal; the single tank trained
    longer does too; and general parts compose, roll out and fit a coupling through the CLI."""
    store = tmp_path / "store"
    for name, steps in (("two", "1500"), ("one", "1500")):
        code, _, err = cli(
            "train", "--data", tanks / f"{name}.h5", "--structure", "general", "--steps", steps, "--store", store,
            "--name", name,
        )  # fmt: skip
        assert code == 0, err
    two = _rollout(cli, "two", tanks / "two_val.h5", store)
    assert two["rollout_error"] < 1.0, two  # cm; 0.77 measured (benchmarks/general.py, seed 0)
    assert two["rollout_share"] < 0.07, two
    one = _rollout(cli, "one", tanks / "one_val.h5", store)
    assert one["rollout_error"] < 0.35, one  # cm; 0.155 measured (benchmarks/general.py, seed 0)
    # Two single tanks side by side: a 2-state composite of general parts, through C.
    C = np.array([[0.0, 0.5], [-0.5, 0.0]])
    np.save(tmp_path / "C.npy", C)
    code, _, err = cli("compose", "one", "one", "--coupling", tmp_path / "C.npy", "--store", store, "--name", "pair")
    assert code == 0, err
    doubled = tmp_path / "doubled.h5"
    import h5py

    with h5py.File(tanks / "two_val.h5") as f, h5py.File(doubled, "w") as g:
        g["states"], g["states_clean"] = h5.array(f, "states"), h5.array(f, "states_clean")
        controls = h5.array(f, "controls")
        g["controls"] = np.concatenate([controls, np.zeros_like(controls)], axis=-1)
        g.attrs["dt"] = f.attrs["dt"]
    pair = _rollout(cli, "pair", doubled, store)
    assert pair["max_power_violation"] <= 1e-3 * pair["mean_state_norm"] ** 2
    code, _, err = cli("fit-coupling", "one", "one", "--data", doubled, "--transitions", "64", "--store", store)
    assert code == 0, err

"""Where R acts, separable energies, and the first-order identifiability check.

The worked examples are exact, in float64: a linear spring-mass-damper (issue 10) and a
linear DC motor (J = [[0, -K], [K, 0]], R = diag(R_a, b)). Trained models come from data
scipy wrote (tests/helpers/reference_systems.py), not phctl.
"""

import json

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import power_rounding, rounding
from helpers.models import load_phnn
from helpers.reference_systems import Part, dataset, simulate, write_h5

from phctl.errors import InvalidInputError, UsageError
from phctl.io.models import decode, encode_phnn
from phctl.io.store import Store
from phctl.models import PHNN, PHNNConfig, check_model, free_directions, patterns, trainable_filter

SMD_J = np.array([[0.0, 1.0], [-1.0, 0.0]])
FULL = np.ones((2, 2), bool)
DIAG = np.eye(2, dtype=bool)
MOMENTUM = np.array([[False, False], [False, True]])
K, L_ARM, J_ROT, R_ARM, B_SHAFT = 0.8, 0.5, 0.1, 1.0, 0.05
MOTOR_J = np.array([[0.0, -K], [K, 0.0]])


def null_vectors(J, R, Q, r_pattern, q_pattern):
    """The null space of (D_Q, D_R) -> (J - R) D_Q - D_R Q, by the same basis, for the direct check."""
    from phctl.models import symmetric_basis

    qb, rb = symmetric_basis(q_pattern), symmetric_basis(r_pattern)
    M = np.stack([((J - R) @ E).ravel() for E in qb] + [(-E @ Q).ravel() for E in rb], axis=1)
    _, s, vt = np.linalg.svd(M)
    rank = int(np.sum(s > 1e-10 * s[0]))
    return [
        (sum(c * E for c, E in zip(v[: len(qb)], qb)), sum(c * E for c, E in zip(v[len(qb) :], rb))) for v in vt[rank:]
    ]


def test_worked_spring_mass_damper_example():
    R, Q = np.diag([0.0, 1.7]), np.eye(2)
    # The other model: the same f, another energy.
    R2, Q2 = np.diag([0.1, 1.6]), np.array([[0.862, 0.086], [0.086, 1.009]])
    np.testing.assert_allclose((SMD_J - R2) @ Q2, (SMD_J - R) @ Q, atol=1e-3)
    assert free_directions(SMD_J, R, Q, FULL, FULL).free_directions == 2
    assert free_directions(SMD_J, R, Q, MOMENTUM, FULL).free_directions == 0
    # Each counted direction really leaves f unchanged to first order.
    directions = null_vectors(SMD_J, R, Q, FULL, FULL)
    assert len(directions) == 2
    for DQ, DR in directions:
        np.testing.assert_allclose((SMD_J - R) @ DQ - DR @ Q, 0, atol=1e-12)
        assert np.linalg.norm(DQ) > 0.1  # the energy moves


def test_linear_dc_motor():
    R, Q = np.diag([R_ARM, B_SHAFT]), np.diag([1 / L_ARM, 1 / J_ROT])
    assert free_directions(MOTOR_J, R, Q, DIAG, FULL).free_directions == 1  # diagonal R, general H
    assert free_directions(MOTOR_J, R, Q, DIAG, DIAG).free_directions == 0  # diagonal R, separable H
    assert free_directions(MOTOR_J, R, Q, FULL, DIAG).free_directions == 1  # full R, separable H
    assert free_directions(MOTOR_J, R, Q, FULL, FULL).free_directions == 2


def test_no_dissipation_and_singular_structure():
    assert free_directions(SMD_J, np.zeros((2, 2)), np.eye(2), np.zeros((2, 2), bool), FULL).free_directions == 0
    # A massless spring alone (J = 0): the data say nothing about H, and the check says so.
    assert (
        free_directions(
            np.zeros((1, 1)), np.zeros((1, 1)), np.eye(1), np.zeros((1, 1), bool), np.ones((1, 1), bool)
        ).free_directions
        == 1
    )


@pytest.mark.parametrize(
    ("kw", "on", "entries"),
    [
        ({}, "momenta", [(1, 1)]),
        ({"dissipation_on": "1"}, "momenta", [(1, 1)]),
        ({"dissipation_on": "0,1"}, "all", [(0, 0), (1, 0), (1, 1)]),
        ({"dissipation_on": "all", "dissipation_diagonal": True}, "all", [(0, 0), (1, 1)]),
        ({"state_dim": 4}, "momenta", [(2, 2), (3, 2), (3, 3)]),
        ({"state_dim": 4, "structure": "interleaved"}, "momenta", [(1, 1), (3, 1), (3, 3)]),
        ({"state_dim": 4, "dissipation_on": "3,0"}, "0,3", [(0, 0), (3, 0), (3, 3)]),
        ({"structure": "custom"}, "all", [(0, 0), (1, 0), (1, 1)]),
    ],
)
def test_dissipation_on_is_normalised(kw, on, entries):
    c = PHNNConfig(**{"state_dim": 2, "control_dim": 1, **kw})
    assert c.dissipation_on == on
    assert list(zip(*map(list, c.dissipation_entries()))) == entries


@pytest.mark.parametrize(
    "kw",
    [
        {"dissipation_on": "momenta", "structure": "custom"},
        {"dissipation_on": "2"},
        {"dissipation_on": "-1"},
        {"dissipation_on": "p"},
        {"input_on": "0,9"},
        {"hamiltonian": "quadratic"},
        {"hamiltonian": "separable", "state_dim": 3, "structure": "custom"},
    ],
)
def test_bad_options_are_refused(kw):
    # An option out of range is a usage error; the data's dimension (an odd state for a separable H) is invalid input.
    with pytest.raises(InvalidInputError if kw.get("state_dim") == 3 else UsageError):
        PHNNConfig(**{"state_dim": 2, "control_dim": 1, **kw})


@pytest.mark.parametrize(
    "kw",
    [
        {"state_dim": 4, "dissipation_on": "momenta"},
        {"state_dim": 4, "structure": "interleaved"},
        {"state_dim": 4, "dissipation_on": "0,3", "dissipation": "constant"},
        {"state_dim": 4, "dissipation_on": "all", "dissipation_diagonal": True, "hamiltonian": "separable"},
        {"state_dim": 4, "structure": "interleaved", "hamiltonian": "separable", "input_on": "momenta", "input": "mlp"},
    ],
)
def test_model_obeys_its_patterns_exactly(x64, kw):
    c = PHNNConfig(**{"control_dim": 2, **kw})
    model = PHNN(c, key=jax.random.PRNGKey(3))
    params, static = eqx.partition(model, trainable_filter(model))
    leaves, tree = jax.tree_util.tree_flatten(params)  # non-zero everywhere, G included
    keys = jax.random.split(jax.random.PRNGKey(4), len(leaves))
    model = eqx.combine(
        jax.tree_util.tree_unflatten(
            tree, [x + 0.5 * jax.random.normal(k, x.shape, x.dtype) for x, k in zip(leaves, keys)]
        ),
        static,
    )
    r_pattern, q_pattern = patterns(c)
    g_rows = np.isin(np.arange(c.state_dim), c.coordinates("input_on"))

    @eqx.filter_jit  # one program, not one per operation
    def terms(model, x):
        return (
            model.dissipation(x),
            jax.hessian(model.hamiltonian)(x),
            model.input_matrix(x),
            model.power_violation(x, jnp.ones(2)),
        )

    for x in jax.random.normal(jax.random.PRNGKey(5), (20, c.state_dim), jnp.float64):
        R, Q, G, violation = (np.asarray(a) for a in terms(model, x))
        assert np.all(R[~r_pattern] == 0)
        assert np.allclose(R, R.T, atol=0)
        assert np.linalg.eigvalsh(R).min() >= -rounding(np.float64, np.abs(R).sum(), terms=len(R))  # eigvalsh's own
        assert np.all(Q[~q_pattern] == 0)
        assert np.all(G[~g_rows] == 0)
        assert np.all(G[g_rows] != 0)
        assert float(violation) <= power_rounding(model, x, jnp.ones(2))  # zero, rounded


def test_stored_objects_without_the_new_fields_load_as_full_r(tmp_path):
    """An object written before dissipation_on existed meant R on every coordinate."""
    model = PHNN(PHNNConfig(2, 1, dissipation_on="all"), key=jax.random.PRNGKey(0))
    header, payload = decode(encode_phnn(model, {}))
    for k in ("dissipation_on", "dissipation_diagonal", "hamiltonian", "input_on"):
        del header["config"][k]
    old = json.dumps(header, sort_keys=True, separators=(",", ":")).encode() + b"\n" + payload
    st = Store(tmp_path / "store")
    loaded = load_phnn(st, st.put(old))
    assert loaded.config.dissipation_on == "all"
    x = jnp.array([0.3, -0.7])
    np.testing.assert_array_equal(loaded.dissipation(x), model.dissipation(x))


def motor_data(N, T, seed):
    """A linear DC motor (phi, p), voltage input on phi, simulated by scipy."""

    def field(x, u):
        h = np.stack([x[..., 0] / L_ARM, x[..., 1] / J_ROT], axis=-1)
        return h @ (MOTOR_J - np.diag([R_ARM, B_SHAFT])).T + u * np.array([1.0, 0.0])

    return dataset(field, 2, 1, N, T, 0.01, seed, [0])


@pytest.fixture(scope="module")
def part_files(tmp_path_factory):
    d = tmp_path_factory.mktemp("parts")
    s, u = dataset(Part("duffing", "linear", a=2.0).field, 2, 1, 16, 100, 0.01, 1, [0])
    ms, mu = motor_data(16, 100, 2)
    np.save(d / "J_motor.npy", MOTOR_J)
    return {
        "duffing": write_h5(d / "duffing.h5", s, u, 0.01),
        "motor": write_h5(d / "motor.h5", ms, mu, 0.01),
        "J_motor": d / "J_motor.npy",
        "dir": d,
    }


def train_and_show(cli, data, store, *flags):
    code, out, err = cli("train", "--data", data, "--steps", "200", "-q", "--store", store, *flags)
    assert code == 0, err
    digest = out.split()[-1]
    code, out, show_err = cli("store", "show", digest, "--store", store)
    assert code == 0
    return err, json.loads(out), show_err


@pytest.mark.parametrize(
    ("flags", "free", "fix"),
    [
        ((), 0, None),
        # 11 s on 2 cores: the DC motor's default case below covers a free direction and its fix
        pytest.param(("--dissipation-on", "all"), 2, "--dissipation-on momenta", marks=pytest.mark.slow),
        # 25-35 s each on 2 cores (a compile of their own): the case above and the DC motor's cover both verdicts
        pytest.param(
            ("--dissipation-on", "all", "--dissipation-diagonal"), 1, "--dissipation-on momenta", marks=pytest.mark.slow
        ),
        pytest.param(
            ("--dissipation-on", "all", "--dissipation-diagonal", "--hamiltonian", "separable"),
            0,
            None,
            marks=pytest.mark.slow,
        ),
    ],
)
def test_train_reports_identifiability_of_a_duffing_part(cli, part_files, tmp_path, flags, free, fix):
    err, header, show_err = train_and_show(cli, part_files["duffing"], tmp_path / "s", *flags)
    assert header["provenance"]["identifiability"]["free_directions"] == free
    if fix:
        assert "not identifiable" in err
        assert fix in err
        assert "NOT identifiable" in show_err
    else:
        assert "not identifiable" not in err
        assert "identifiable to first order" in show_err


@pytest.mark.parametrize(
    ("flags", "free", "fix"),
    [
        (("--dissipation-diagonal",), 1, "--hamiltonian separable"),
        # 28 s of CPU: the Duffing part's two default cases cover the verdict without a free direction
        pytest.param(("--dissipation-diagonal", "--hamiltonian", "separable"), 0, None, marks=pytest.mark.slow),
        # full R: it takes both (30 s on 2 cores; the two above cover the report and its fix)
        pytest.param((), 2, "--dissipation-diagonal --hamiltonian separable", marks=pytest.mark.slow),
    ],
)
def test_train_reports_identifiability_of_a_dc_motor(cli, part_files, tmp_path, flags, free, fix):
    err, header, _ = train_and_show(
        cli, part_files["motor"], tmp_path / "s", "--structure-file", part_files["J_motor"], *flags
    )
    assert header["config"]["dissipation_on"] == "all"  # the default for a J from a file
    assert header["provenance"]["identifiability"]["free_directions"] == free
    if free:
        assert "not identifiable" in err
        assert fix in err
    else:
        assert "not identifiable" not in err


def test_bad_dissipation_options_write_nothing(cli, part_files, tmp_path):
    store = tmp_path / "s"
    for flags, expected in (
        (("--dissipation-on", "7"), 2),  # out of range: the command line's
        (("--dissipation-on", "momenta", "--structure-file", part_files["J_motor"]), 2),  # options that contradict
        (("--input-on", "x"), 3),  # a coordinate name the data file does not record
    ):
        code, out, err = cli("train", "--data", part_files["duffing"], "--store", store, "-q", *flags)
        assert code == expected, err
        assert out == ""
        assert len(err.strip().splitlines()) == 1
        assert "Traceback" not in err
    assert not store.exists()


def test_check_model_on_trained_models_matches_the_exact_count(part_files):
    """check_model on a PHNN counts what free_directions counts for its own averaged R and Hessian."""
    from phctl.models import linearisation

    states = motor_data(4, 50, 3)[0]
    for config, expected in (
        (PHNNConfig(2, 1, structure="custom", dissipation_diagonal=True), 1),
        (PHNNConfig(2, 1, structure="custom", dissipation_diagonal=True, hamiltonian="separable"), 0),
    ):
        model = PHNN(config, J=MOTOR_J, key=jax.random.PRNGKey(0))
        result, fix = check_model(model, states)
        J, R, Q = linearisation(model, states)
        assert result.free_directions == expected == free_directions(J, R, Q, *patterns(model.config)).free_directions
        assert (fix is None) == (expected == 0)
        np.testing.assert_allclose(J, MOTOR_J, atol=1e-7)


def test_scipy_reference_matches_its_own_energy_balance():
    """The reference simulator is right: dH/dt = -grad H^T R grad H along an unforced trajectory."""
    part = Part("cosh", "cubic", m=1.2, k=0.8, b=1.0)
    x = simulate(lambda x, u: part.field(x, u), np.array([[0.9, -0.4]]), np.zeros((1, 200, 1)), 0.01)[0]

    def energy(x):
        return x[..., 1] ** 2 / (2 * part.m) + part.k * (np.cosh(x[..., 0]) - 1)

    g = part.grad_h(x)
    power = -part.r22(x) * g[:, 1] ** 2
    dH = energy(x[1:]) - energy(x[:-1])
    np.testing.assert_allclose(dH, 0.005 * (power[1:] + power[:-1]), rtol=1e-3, atol=1e-8)


@pytest.mark.slow
def test_heterogeneous_composite_through_the_cli(cli, tmp_path):
    """A Duffing part (linear damping) and a linear part (quadratic damping), each learned from
    its own scipy data with the defaults, composed by the known C and by C fitted from 4
    transitions: accurate, and far better than with the paper's full R (about 60 s)."""
    from helpers.reference_systems import PAIR_COUPLING, pair_field

    parts = (Part("duffing", "linear", m=1.0, k=1.0, a=2.0, b=0.5), Part("linear", "quadratic", m=0.8, k=1.5, b=0.8))
    files = {}
    for i, p in enumerate(parts):
        files[i] = write_h5(tmp_path / f"part{i}.h5", *dataset(p.field, 2, 1, 100, 500, 0.01, 11 + i, [0]), 0.01)
    comp = dataset(lambda x, u: pair_field(parts, x, u), 4, 2, 20, 500, 0.01, 13, [1])
    write_h5(tmp_path / "comp.h5", *comp, 0.01)
    write_h5(tmp_path / "pool.h5", *dataset(lambda x, u: pair_field(parts, x, u), 4, 2, 20, 500, 0.01, 14, [1]), 0.01)
    np.save(tmp_path / "C.npy", PAIR_COUPLING)
    store = ("--store", tmp_path / "store")
    errors = {}
    for variant in ("momenta", "all"):
        subs = []
        for i in (0, 1):
            code, out, err = cli("train", "--data", files[i], "--dissipation-on", variant, "--seed", 5, "-q", *store)
            assert code == 0, err
            subs.append(out.split()[-1])
        code, out, err = cli("compose", *subs, "--coupling", tmp_path / "C.npy", *store)
        assert code == 0, err
        code, out, err = cli("rollout", out.split()[-1], "--data", tmp_path / "comp.h5", "--json", *store)
        m = json.loads(out)
        errors[variant] = m["one_step_error"] / m["identity_one_step_error"]
        if variant == "momenta":
            assert errors[variant] < 0.01, m
            assert m["rollout_error"] < 0.05 * m["mean_state_norm"], m
            c_errors = []
            for seed in range(5):
                code, out, err = cli(
                    "fit-coupling",
                    *subs,
                    "--data",
                    tmp_path / "pool.h5",
                    "--transitions",
                    4,
                    "--seed",
                    seed,
                    "--out",
                    tmp_path / f"C{seed}.npy",
                    *store,
                )
                assert code == 0, err
                c_errors.append(np.max(np.abs(np.load(tmp_path / f"C{seed}.npy") - PAIR_COUPLING)))
            assert np.median(c_errors) < 1e-2, c_errors
    assert errors["all"] > 2 * errors["momenta"], errors

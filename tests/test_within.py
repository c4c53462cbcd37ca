"""Learning one part inside an assembly (``train --within``): the assembly's numerics in float64,
the identifiability given the frozen parts and C, bad input, and the learned part recomposed
into other assemblies against the same part learned from its own data. Every assembly here is
simulated by scipy from its physics written out (helpers/assemblies.py), not by phctl."""

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers.assemblies import MassChain, MotorShaftArm, arm_data, chain_data, motor_arm_data
from helpers.models import load_phnn
from helpers.reference_systems import simulate, write_h5

from phctl.io.store import Store
from phctl.io.systemfile import read_parts_file
from phctl.models import PHNNConfig, free_directions, patterns, trainable_filter
from phctl.systems import chain_coupling
from phctl.training import assemble_with, assembly_filter, init_model

DT = 0.02
ARM = "pendulum:m=0.3,l=0.5"


@pytest.fixture(scope="module")
def motor_arm(tmp_path_factory):
    """A small motor-shaft-arm recording, and its system file with the arm to learn."""
    root = tmp_path_factory.mktemp("within")
    system = MotorShaftArm()
    write_h5(root / "assembly.h5", *motor_arm_data(system, 6, 60, DT, 0), DT)
    (root / "within.toml").write_text(system.file(""))
    return root, system


def _objects(store) -> list:
    objects = store / "objects"
    return [p for p in objects.rglob("*") if p.is_file()] if objects.exists() else []


def test_the_scipy_assemblies_are_the_kinds_wired_by_their_files(tmp_path, x64):
    """The helpers' hand-written fields are the system files' composites, in float64: what the
    tests below learn from is the system the files describe."""
    rng = np.random.default_rng(0)
    chain = MassChain((1.0, 0.8, 1.2), (1.2, 1.5, 0.9), (0.3, 0.5, 0.2))
    for system, text, n, m in (
        (MotorShaftArm(), MotorShaftArm().file("known = true"), 5, 2),
        (chain, chain.file(9), 6, 3),
    ):
        (tmp_path / "s.toml").write_text(text)
        wiring = read_parts_file(tmp_path / "s.toml", x64=True).wiring
        from phctl.systems import assemble

        composite = assemble(wiring.parts, wiring.coupling())
        x, u = rng.uniform(-1, 1, (8, n)), rng.uniform(-1, 1, (8, m))
        ours = jax.vmap(composite.vector_field)(jnp.asarray(x), jnp.asarray(u))
        np.testing.assert_allclose(np.asarray(ours), system.field(x, u), rtol=1e-13, atol=1e-13)


def test_an_assembly_is_its_composite_and_trains_only_the_part(x64):
    chain = MassChain((1.0, 0.8, 1.2), (1.2, 1.5, 0.9), (0.3, 0.5, 0.2))
    from phctl.systems import parse_subsystem

    parts = [parse_subsystem(chain.spec(i), dtype=np.float64) for i in range(3)]
    model = init_model(PHNNConfig(2, 1, width=8, quadratic=False), 0)
    C = chain_coupling(3)
    assembly = assemble_with(parts, 1, model, C, np.ones(6))
    from phctl.systems import assemble

    plain = assemble([parts[0], model, parts[2]], C)
    x, u = jnp.asarray(np.random.default_rng(1).uniform(-1, 1, (6,))), jnp.ones(3)
    np.testing.assert_array_equal(np.asarray(assembly.vector_field(x, u)), np.asarray(plain.vector_field(x, u)))
    spec = assembly_filter(assembly)
    chosen = sum(jax.tree_util.tree_leaves(spec))
    assert chosen == sum(jax.tree_util.tree_leaves(trainable_filter(model))) > 0
    assert not any(jax.tree_util.tree_leaves(spec.composite.models[0]))  # the known neighbours: frozen
    assert spec.error_scale is False
    assert assembly.with_part(parts[1]).part == parts[1]


@pytest.mark.parametrize(("dissipation_on", "hamiltonian", "alone"), [("all", "general", 2), ("all", "separable", 1)])
def test_the_assembly_determines_what_the_part_alone_leaves_free(dissipation_on, hamiltonian, alone):
    """A linear spring-mass-damper with R free on both coordinates: its own data leave 2 (general
    H) or 1 (separable) free directions; as the middle of a chain, C ties its grad H to its
    neighbours' equations and none is left. Without C (no connection) the count is the part's own."""
    J, R, Q = np.array([[0.0, 1.0], [-1.0, 0.0]]), np.diag([0.0, 1.7]), np.eye(2)
    config = PHNNConfig(2, 1, dissipation_on=dissipation_on, hamiltonian=hamiltonian)
    assert free_directions(J, R, Q, *patterns(config)).free_directions == alone
    Jc, Rc, Qc = np.kron(np.eye(3), J), np.kron(np.eye(3), R), np.kron(np.eye(3), Q)
    assert free_directions(Jc, Rc, Qc, *patterns(config), offset=2).free_directions == alone
    assert free_directions(Jc + chain_coupling(3), Rc, Qc, *patterns(config), offset=2).free_directions == 0
    assert free_directions(Jc + chain_coupling(3), Rc, Qc, *patterns(config), offset=4).free_directions == 0


@pytest.mark.parametrize(
    ("edit", "args", "code", "message"),
    [
        (None, ("--part", "elbow"), 3, "--part 'elbow' is not among its parts: motor, shaft, arm"),
        (("known = true\n[[part]]\nname = \"shaft\"", "[[part]]\nname = \"shaft\""), ("--part", "arm"), 3,
         "part 'motor' is neither known nor a stored model"),
        (("known = true\n[[part]]\nname = \"shaft\"", 'model = "nomotor"\n[[part]]\nname = "shaft"'),
         ("--part", "arm"), 4, "nomotor"),
        (("gain = 1.0", 'gain = "fit"'), ("--part", "arm"), 3, "fit them first with phctl fit-coupling --spec"),
        (None, ("--part", "arm", "--horizon", "999"), 2, "horizon"),
        (None, ("--part", "arm", "--test", "{data}"), 2, "--within does not take --test"),
        (None, ("--part", "arm", "--refine", "5", "--val-fraction", "0.2"), 2, "leave out --refine"),
        (None, ("--part", "arm", "--restarts", "2", "--val-fraction", "0.2"), 2, "leave out --restarts"),
        (None, ("--part", "arm", "--velocities"), 2, "--within does not take --velocities with a diagonal mass"),
        (None, ("--part", "arm", "--mass", "constant"), 2, "is the mass of measured --velocities"),
        (None, ("--part", "arm", "--input-map", "identity"), 2, "give --velocities too"),
        (None, ("--part", "arm", "--overflow", "0"), 2, "--within does not take --overflow"),
    ],
)  # fmt: skip
def test_bad_input_is_one_line_and_writes_nothing(cli, motor_arm, tmp_path, edit, args, code, message):
    root, _ = motor_arm
    text = (root / "within.toml").read_text()
    if edit is not None:
        assert edit[0] in text
        text = text.replace(edit[0], edit[1], 1)
    (tmp_path / "s.toml").write_text(text)
    data = root / "assembly.h5"
    args = tuple(str(a).format(data=data) for a in args)
    store = tmp_path / "store"
    got, _, err = cli("train", "--within", tmp_path / "s.toml", "--data", data, "--store", store, "--name", "x", *args)
    assert got == code, err
    assert message in err
    assert len(err.strip().splitlines()) == 1
    assert not _objects(store)


def test_data_of_other_dimensions_and_a_part_that_does_not_move_are_refused(cli, motor_arm, tmp_path):
    root, system = motor_arm
    write_h5(tmp_path / "arm.h5", *arm_data(system, 2, 20, DT, 1), DT)
    store = tmp_path / "store"
    code, _, err = cli("train", "--within", root / "within.toml", "--part", "arm", "--data", tmp_path / "arm.h5",
                       "--store", store)  # fmt: skip
    assert code == 3
    assert "states have dimension 2 but the parts of" in err
    assert "5 coordinates" in err
    import h5py

    with h5py.File(root / "assembly.h5") as f:
        states, controls = np.asarray(f["states"]), np.asarray(f["controls"])
    states[..., 3:] = 0.25  # the arm held still (the shaft then twists freely: not physics, but what a log could hold)
    write_h5(tmp_path / "still.h5", states, controls, DT)
    code, _, err = cli("train", "--within", root / "within.toml", "--part", "arm", "--data", tmp_path / "still.h5",
                       "--store", store)  # fmt: skip
    assert code == 3
    assert "part arm's coordinates (arm.theta, arm.p) do not vary" in err
    code, _, err = cli("train", "--part", "arm", "--data", tmp_path / "still.h5", "--store", store)
    assert code == 2
    assert "give --within" in err
    assert not _objects(store)


@pytest.mark.slow  # 40 s on 2 busy cores: the composite's training program, the report's, the linear start's
def test_a_part_learned_inside_is_stored_with_its_assembly_and_composes_elsewhere(cli, motor_arm, tmp_path):
    """End to end, tiny: learn the arm inside, check what it records, put it in another assembly
    (another shaft and motor) and roll that out on scipy's data of it."""
    root, system = motor_arm
    store = tmp_path / "store"
    code, out, err = cli("train", "--within", root / "within.toml", "--part", "arm", "--data", root / "assembly.h5",
                         "--structure-of", ARM, "--steps", "30", "--width", "8", "--name", "armin",
                         "--store", store)  # fmt: skip
    assert code == 0, err
    assert "learned part arm inside the assembly" in err
    assert "identifiability of arm given the frozen parts and C: 0 free direction(s)" in err
    digest = out.split()[-1]
    st = Store(store)
    model = load_phnn(st, digest)
    assert (model.state_dim, model.control_dim) == (2, 1)
    code, out, _ = cli("store", "show", digest, "--store", store)
    provenance = json.loads(out)["provenance"]
    within = provenance["within"]
    assert within["part"] == "arm"
    assert [p["name"] for p in within["parts"]] == ["motor", "shaft"]
    assert all(len(p["hash"]) == 64 and p["known"] for p in within["parts"])
    assert within["connections"] == [{"a": "shaft.dq", "b": "motor.p", "gain": 1.0},
                                     {"a": "shaft.dq", "b": "arm.p", "gain": -1.0}]  # fmt: skip
    import hashlib

    assert within["system_sha256"] == hashlib.sha256((root / "within.toml").read_bytes()).hexdigest()
    assert provenance["data_sha256"]
    assert provenance["identifiability"]["free_directions"] == 0
    assert provenance["linear_start"]["fitted_in"] == "the assembly"
    assert provenance["part"]["kind"] == "pendulum"
    other = MotorShaftArm(k=3.5, K=1.0, R=0.8, J=0.15)
    (tmp_path / "other.toml").write_text(other.file('model = "armin"'))
    write_h5(tmp_path / "other.h5", *motor_arm_data(other, 2, 40, DT, 5), DT)
    code, _, err = cli("compose", "--spec", tmp_path / "other.toml", "--name", "other", "--store", store)
    assert code == 0, err
    code, out, err = cli("rollout", "other", "--data", tmp_path / "other.h5", "--store", store, "--json")
    assert code == 0, err
    assert np.isfinite(json.loads(out)["rollout_error"])


def _rollout(cli, store, name, data) -> dict:
    code, out, err = cli("rollout", name, "--data", data, "--store", store, "--json")
    assert code == 0, err
    return json.loads(out)


@pytest.mark.slow
def test_the_arm_learned_inside_recomposes_as_well_as_the_arm_learned_alone(cli, tmp_path):
    """The issue's target: the arm learned inside the motor-shaft-arm assembly, recomposed with
    another shaft and another motor, has one-step and rollout errors within 1.5x of the arm
    learned from its own recording (same steps, width and seed)."""
    system = MotorShaftArm()
    write_h5(tmp_path / "assembly.h5", *motor_arm_data(system, 16, 200, DT, 0), DT)
    write_h5(tmp_path / "arm.h5", *arm_data(system, 16, 200, DT, 1), DT)
    (tmp_path / "within.toml").write_text(system.file(""))
    other = MotorShaftArm(k=3.5, K=1.0, R=0.8, J=0.15)
    write_h5(tmp_path / "other.h5", *motor_arm_data(other, 8, 200, DT, 2), DT)
    store, common = tmp_path / "store", ("--structure-of", ARM, "--steps", "2000", "--width", "16")
    code, _, err = cli("train", "--within", tmp_path / "within.toml", "--part", "arm",
                       "--data", tmp_path / "assembly.h5", *common, "--name", "inside", "--store", store)  # fmt: skip
    assert code == 0, err
    code, _, err = cli("train", "--data", tmp_path / "arm.h5", *common, "--name", "alone", "--store", store)
    assert code == 0, err
    metrics = {}
    for who in ("inside", "alone"):
        (tmp_path / f"{who}.toml").write_text(other.file(f'model = "{who}"'))
        code, _, err = cli("compose", "--spec", tmp_path / f"{who}.toml", "--name", f"o{who}", "--store", store)
        assert code == 0, err
        metrics[who] = _rollout(cli, store, f"o{who}", tmp_path / "other.h5")
    for key in ("one_step_error", "rollout_error"):
        assert metrics["inside"][key] <= 1.5 * metrics["alone"][key], (key, metrics)


def _in_velocities(system: MotorShaftArm, states: np.ndarray) -> np.ndarray:
    """The assembly's states with the arm's momentum as its angular velocity, as an encoder gives it."""
    states = states.copy()
    states[..., 4] /= system.m * system.l**2
    return states


@pytest.mark.slow  # about 90 s on 2 busy cores: the assembly's programs with a linkage part
def test_an_arm_in_velocities_learned_inside_has_its_mass_fixed_by_the_assembly(cli, tmp_path):
    """The arm recorded in (angle, angular velocity) inside the motor-shaft-arm assembly, learned
    with --velocities --mass constant: the known shaft and motor fix the scale its own data leave
    free, so its mass m l^2 comes out absolute (measured 0.07505 against 0.075), the note says so,
    and the part recomposes with another shaft and motor (rollout share measured 0.21)."""
    system, other = MotorShaftArm(), MotorShaftArm(k=3.5, K=1.0, R=0.8, J=0.15)
    states, controls = motor_arm_data(system, 16, 200, DT, 0)
    write_h5(tmp_path / "assembly.h5", _in_velocities(system, states), controls, DT)
    (tmp_path / "within.toml").write_text(system.file(""))
    store = tmp_path / "store"
    code, out, err = cli("train", "--within", tmp_path / "within.toml", "--part", "arm", "--data",
                         tmp_path / "assembly.h5", "--velocities", "--mass", "constant", "--steps", "2000",
                         "--width", "16", "--name", "arm", "--store", store)  # fmt: skip
    assert code == 0, err
    assert "fix the scale of arm's H, mass M and R" in err
    arm = load_phnn(Store(store), out.split()[-1])
    mass = float(arm.mass_matrix(jnp.zeros(2))[0, 0])
    assert mass == pytest.approx(system.m * system.l**2, rel=0.05)
    states, controls = motor_arm_data(other, 8, 200, DT, 2)
    write_h5(tmp_path / "other.h5", _in_velocities(other, states), controls, DT)
    (tmp_path / "other.toml").write_text(other.file('model = "arm"'))
    code, _, err = cli("compose", "--spec", tmp_path / "other.toml", "--name", "other", "--store", store)
    assert code == 0, err
    assert _rollout(cli, store, "other", tmp_path / "other.h5")["rollout_share"] < 0.4


def _drift_error(model, field, states, controls) -> float:
    """The mean error of the unforced vector field (u = 0) at the states of a recording: what H and
    R give. G is learned only where a recording drives the part's input, which the chain does not."""
    x, u = states[:, :-1].reshape(-1, states.shape[-1]), 0 * controls.reshape(-1, controls.shape[-1])
    ours = np.asarray(jax.vmap(model.vector_field)(jnp.asarray(x, jnp.float32), jnp.asarray(u, jnp.float32)))
    return float(np.mean(np.linalg.norm(ours - field(x, u), axis=-1)))


@pytest.mark.slow
def test_the_middle_of_a_chain_learned_inside_fits_its_own_motion(cli, tmp_path):
    """The middle part of a three-part chain, learned inside it (its neighbours known, the first
    mass driven), against the part learned from its own recording: its unforced vector field at
    the states of the part's own recording within 2x, and recomposed into a chain of other
    neighbours within 1.5x. (Measured: 0.0101 against 0.0155, and a rollout error of 0.0164
    against 0.0340.)"""
    chain = MassChain((1.0, 0.8, 1.2), (1.2, 1.5, 0.9), (0.3, 0.5, 0.2))
    write_h5(tmp_path / "chain.h5", *chain_data(chain, 16, 200, 0.05, 0, [0]), 0.05)
    (tmp_path / "chain.toml").write_text(chain.file(1))
    rng = np.random.default_rng(3)
    x0, u = rng.uniform(-1, 1, (16, 2)), rng.uniform(-1, 1, (16, 1, 1)) * np.ones((1, 200, 1))
    alone_states = simulate(chain.part_field(1), x0, u, 0.05)
    write_h5(tmp_path / "alone.h5", alone_states, u, 0.05)
    store, common = tmp_path / "store", ("--structure-of", chain.spec(1), "--steps", "2000", "--width", "16")
    code, out, err = cli("train", "--within", tmp_path / "chain.toml", "--part", "m1", "--data", tmp_path / "chain.h5",
                         *common, "--name", "inside", "--store", store)  # fmt: skip
    assert code == 0, err
    inside = load_phnn(Store(store), out.split()[-1])
    code, out, err = cli("train", "--data", tmp_path / "alone.h5", *common, "--name", "alone", "--store", store)
    assert code == 0, err
    alone = load_phnn(Store(store), out.split()[-1])
    errors = {
        name: _drift_error(m, chain.part_field(1), alone_states, u)
        for name, m in (("inside", inside), ("alone", alone))
    }
    assert errors["inside"] <= 2 * errors["alone"], errors
    other = MassChain((0.7, 0.8, 1.5), (2.0, 1.5, 0.6), (0.1, 0.5, 0.4))
    write_h5(tmp_path / "other.h5", *chain_data(other, 8, 200, 0.05, 4, [2]), 0.05)
    metrics = {}
    for who in ("inside", "alone"):
        (tmp_path / f"{who}.toml").write_text(other.file(1, who))
        code, _, err = cli("compose", "--spec", tmp_path / f"{who}.toml", "--name", f"o{who}", "--store", store)
        assert code == 0, err
        metrics[who] = _rollout(cli, store, f"o{who}", tmp_path / "other.h5")
    for key in ("one_step_error", "rollout_error"):
        assert metrics["inside"][key] <= 1.5 * metrics["alone"][key], (key, metrics)


@pytest.mark.slow  # about 2 minutes on 2 cores: the 10-part composite's programs
def test_the_middle_of_a_ten_part_chain_driven_at_its_own_mass_fits_its_own_motion(cli, tmp_path):
    """Issue 39's chain target: part 5 of a ten-part chain, learned inside it from a recording that
    drives the first mass and its own, against the part learned from its own recording: its
    unforced vector field at the states of the part's own recording within 2x (benchmarks/within.py
    --only chain-10 --chain-forced 0,middle: 0.0081 against 0.0086; with the first mass alone
    driven, 2.3x, the chain moving the part over less of its range)."""
    rng = np.random.default_rng(20)
    masses, springs = tuple(rng.uniform(0.7, 1.3, 10).round(2)), tuple(rng.uniform(0.8, 1.6, 10).round(2))
    chain = MassChain(masses, springs, tuple(rng.uniform(0.1, 0.5, 10).round(2)))
    write_h5(tmp_path / "chain.h5", *chain_data(chain, 16, 200, 0.05, 0, [0, 5]), 0.05)
    (tmp_path / "chain.toml").write_text(chain.file(5))
    x0, force = np.random.default_rng(3).uniform(-1, 1, (16, 2)), np.random.default_rng(4).uniform(-1, 1, (16, 1, 1))
    u = force * np.ones((1, 200, 1))
    alone_states = simulate(chain.part_field(5), x0, u, 0.05)
    write_h5(tmp_path / "alone.h5", alone_states, u, 0.05)
    store, common = tmp_path / "store", ("--structure-of", chain.spec(5), "--steps", "2000", "--width", "16", "-q")
    code, out, err = cli("train", "--within", tmp_path / "chain.toml", "--part", "m5", "--data", tmp_path / "chain.h5",
                         *common, "--store", store)  # fmt: skip
    assert code == 0, err
    inside = load_phnn(Store(store), out.split()[-1])
    code, out, err = cli("train", "--data", tmp_path / "alone.h5", *common, "--store", store)
    assert code == 0, err
    alone = load_phnn(Store(store), out.split()[-1])
    errors = {
        name: _drift_error(m, chain.part_field(5), alone_states, u)
        for name, m in (("inside", inside), ("alone", alone))
    }
    assert errors["inside"] <= 2 * errors["alone"], errors


def test_a_frozen_ensemble_is_refused_and_the_file_names_its_models(cli, motor_arm, tmp_path):
    """A frozen part is one submodel: an ensemble named as a part's model is refused in one line
    (its members, NAME-SEED, are not)."""
    from phctl.io.models import encode_ensemble, encode_known, put_named
    from phctl.systems import parse_subsystem

    root, _ = motor_arm
    store = tmp_path / "store"
    st = Store(store)
    members = [encode_known(parse_subsystem(f"dc-motor:L=0.5,R=1,K={k},J=0.1,b=0.05")) for k in (0.8, 0.9)]
    digests = put_named(st, members, ["motors-0", "motors-1"])
    put_named(st, [encode_ensemble(digests, {})], ["motors"])
    before = sorted(_objects(store))
    text = (root / "within.toml").read_text().replace("known = true", 'model = "motors"', 1)
    (tmp_path / "s.toml").write_text(text)
    code, _, err = cli("train", "--within", tmp_path / "s.toml", "--part", "arm", "--data", root / "assembly.h5",
                       "--store", store)  # fmt: skip
    assert code == 3, err
    assert "model 'motors' is an ensemble; a frozen part is one submodel" in err
    assert len(err.strip().splitlines()) == 1
    assert sorted(_objects(store)) == before

"""`--overflow I`: a store with a top (a tank that spills). A sharp learned gate cuts the inputs'
flow into coordinate I above a learned level and routes the cut flow to the other coordinates
(docs/general.md, "Overflow"). Exact identities in float64 (the gate leaves G an input matrix,
so the power balance holds), the start's orientation and level, the stored config, and a tank
integrated by scipy that overflows, trained and rolled out through the CLI."""

import json

import equinox as eqx
import h5py
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import power_rounding, power_violation, spread_units
from helpers.tanks import AREA, GRAVITY, ORIFICE
from scipy.integrate import solve_ivp

from phctl.errors import UsageError
from phctl.models import OVERFLOW_QUANTILES, OVERFLOW_WIDTH, PHNN, ModelForm, PHNNConfig
from phctl.training import Windows, make_windows
from phctl.training._linear import hidden_changed, prepared, start_overflow

TOP = 30.0  # cm: the overflowing tank's rim


def _drawn(model: PHNN, seed: int) -> PHNN:
    """The networks' last biases and the gate's shares drawn at order one, so that G, J and R are
    far from zero and the cut flow is routed somewhere."""
    rng = np.random.default_rng(seed)

    def where(m: PHNN) -> list:
        nets = (m.structure_net, m.dissipation_net, m.hamiltonian_net, m.input_net)
        return [net.layers[-1].bias for net in nets if net is not None] + [m.overflow_param]

    leaves = [jnp.asarray(rng.normal(size=b.shape)) for b in where(model)]
    leaves[-1] = leaves[-1].at[-1].set(np.log(20.0))  # a sharp gate: 0.05 of a standard deviation
    return eqx.tree_at(where, model, leaves)


def test_the_config_names_one_store_and_leaves_other_models_unchanged():
    config = ModelForm(structure="general", overflow=" 1 ").config(2, 1)
    assert config.overflow == "1"
    assert config.overflow_index == 1
    assert config.to_json()["overflow"] == "1"
    assert "overflow" not in PHNNConfig(2, 1, structure="general").to_json()  # older models' bytes and hashes
    assert PHNN(PHNNConfig(2, 1), key=jax.random.PRNGKey(0)).overflow_param is None


@pytest.mark.parametrize(
    ("change", "says"),
    [
        ({"overflow": "0,1"}, "one coordinate"),
        ({"overflow": "2"}, "0..1"),
        ({"overflow": "x"}, "one 0-based state index"),
        ({"overflow": "0", "input": "none"}, "input none"),
        ({"overflow": "0", "control_dim": 0}, "no inputs"),
        ({"overflow": "0", "input_on": "1"}, "input_on"),
    ],
)
def test_an_overflow_it_cannot_gate_is_refused(change, says):
    fields = {"state_dim": 2, "control_dim": 1, "structure": "general", **change}
    with pytest.raises(UsageError, match=says) as raised:
        PHNNConfig(**fields)
    assert "overflow" in raised.value.params


@pytest.mark.parametrize("input_kind", ["constant", "mlp"])
def test_the_gate_cuts_the_store_s_inflow_routes_it_and_keeps_the_model_passive(x64, input_kind):
    """Row i of G becomes (1 - s) G_i and each other row j gains s a_j G_i (in the standardised
    units, so a_j s_j / s_i in the data's); with s from 0 below the level to 1 above it. dH/dt =
    -grad H . R grad H + y . u holds to rounding wherever the gate is."""
    n = 3
    config = PHNNConfig(n, 1, structure="general", input=input_kind, overflow="1", units=spread_units(n))
    model = _drawn(PHNN(config, key=jax.random.PRNGKey(4)), 5)
    plain = eqx.tree_at(lambda m: m.overflow_param, model, None)
    values = model.overflow_values()
    assert values is not None
    units = spread_units(n)
    level = units.center[1] + units.scale[1] * float(model.overflow_param[-2])  # pyright: ignore[reportOptionalSubscript]
    assert values["level"] == pytest.approx(level, rel=1e-14)
    assert values["width"] == pytest.approx(units.scale[1] / 20.0, rel=1e-14)
    rng = np.random.default_rng(0)
    for offset in (-10.0, -1.0, 0.0, 1.0, 10.0):  # in gate widths from the level
        x = jnp.asarray(np.asarray(units.center) + rng.normal(size=n) * np.asarray(units.scale))
        x = x.at[1].set(values["level"] + offset * values["width"])
        gate = model.overflow_gate(x)
        assert gate is not None
        s = float(gate)
        assert s == pytest.approx(1 / (1 + np.exp(-offset)), rel=1e-12)
        G, G0 = np.asarray(model.input_matrix(x)), np.asarray(plain.input_matrix(x))
        np.testing.assert_allclose(G[1], (1 - s) * G0[1], rtol=1e-12, atol=1e-15)
        for j in (0, 2):
            np.testing.assert_allclose(G[j], G0[j] + s * values["shares"][j] * G0[1], rtol=1e-12, atol=1e-15)
        u = jnp.asarray(rng.normal(scale=20.0, size=1))
        assert power_violation(model, x, u) <= power_rounding(model, x, u)


def _hidden_start(seed: int) -> tuple[PHNN, Windows]:
    """A linear start of one measured and one hidden coordinate with a learned J whose input lowers
    the hidden coordinate, and windows of a recording."""
    config = ModelForm(hidden=1, structure="general", input="constant", overflow="1").config(1, 1)
    model = PHNN(config, key=jax.random.PRNGKey(seed))
    model = eqx.tree_at(
        lambda m: (m.structure_net.layers[-1].bias, m.input_param, m.quadratic_factor, m.overflow_param),
        model,
        (jnp.asarray([0.4]), jnp.asarray([[0.3], [-0.8]]), jnp.asarray([[1.0, 0.0], [0.2, 0.7]]), None),
    )
    model = prepared(model)  # a linear start's networks: their constants
    rng = np.random.default_rng(seed)
    states = np.cumsum(rng.normal(scale=0.05, size=(1, 80, 1)), axis=1)
    controls = rng.normal(size=(1, 79, 1))
    return model, make_windows(states, controls, np.full((1, 79), 0.1), None, 20)


def test_the_start_turns_a_hidden_store_round_and_puts_the_level_at_its_top(x64):
    """Where the inputs lower the hidden coordinate, the start flips it (the same outputs); the gate
    is then placed at one of OVERFLOW_QUANTILES of the coordinate's values over the windows'
    rollouts (here with one evaluation of the fit, which cannot move it, so the placement shows)."""
    from phctl.training._linear import _hidden_values

    model, windows = _hidden_start(0)
    started = start_overflow(model, windows, steps=1)
    assert float(started.input_matrix(jnp.zeros(2))[1, 0]) > 0  # the inputs now raise it
    flipped = hidden_changed(model, np.array([-1.0]), np.zeros(1))
    before = np.asarray(_hidden_values(model, windows))
    after = np.asarray(_hidden_values(flipped, windows))
    np.testing.assert_allclose(after, -before, rtol=1e-12, atol=1e-14)  # turned round, nothing else
    gate = np.asarray(started.overflow_param)
    np.testing.assert_array_equal(gate[:2], 0.0)  # routing nothing yet
    assert np.min(np.abs(np.quantile(after, OVERFLOW_QUANTILES) - gate[-2])) < 1e-12
    assert gate[-1] == pytest.approx(np.log(1 / OVERFLOW_WIDTH), rel=1e-12)


def _spilling_tank(path, *, samples: int, seed: int, noise: float = 0.2) -> np.ndarray:
    """One tank of rim TOP cm (Torricelli outflow; above the rim the inflow spills away), fed by a
    pump held for random stretches, integrated by scipy and written by h5py with the level
    named. Returns the noise-free levels."""
    rng = np.random.default_rng(seed)
    flows = np.repeat(rng.uniform(8.0, 30.0, samples // 25 + 1), 25)[: samples - 1, None]

    def field(_, y, u):
        level = max(y[0], 0.0)
        rate = (u - ORIFICE * np.sqrt(2 * GRAVITY * level)) / AREA
        return [0.0 if level >= TOP and rate > 0 else rate]

    x, clean = np.array([10.0]), []
    for u in flows[:, 0]:
        clean.append(x)
        x = solve_ivp(field, (0.0, 2.0), x, args=(u,), rtol=1e-9, atol=1e-9, max_step=0.05).y[:, -1]
    levels = np.vstack([*clean, x])
    with h5py.File(path, "w") as f:
        f.create_dataset("states", data=(levels + noise * rng.standard_normal(levels.shape))[None])
        f.create_dataset("states_clean", data=levels[None])
        f.create_dataset("controls", data=flows[None])
        f.attrs["dt"] = 2.0
        f.attrs["coordinates"] = json.dumps(["level"])
    return levels


@pytest.fixture(scope="module")
def spilling(tmp_path_factory):
    d = tmp_path_factory.mktemp("spilling")
    levels = _spilling_tank(d / "tank.h5", samples=800, seed=0)
    assert 0.1 < np.mean(levels >= TOP - 1e-6) < 0.5  # the rim is reached, and left
    _spilling_tank(d / "tank_val.h5", samples=400, seed=1)
    return d


def test_cli_trains_an_overflow_by_name_and_store_show_prints_its_top(cli, spilling, tmp_path):
    store = tmp_path / "store"
    code, out, err = cli(
        "train", "--data", spilling / "tank.h5", "--structure", "general", "--overflow", "level",
        "--steps", "20", "--store", store, "--name", "t",
    )  # fmt: skip
    assert code == 0, err
    code, out, err = cli("store", "show", "t", "--store", store)
    assert code == 0, err
    overflow = json.loads(out)["provenance"]["overflow"]
    assert overflow["coordinate"] == 0
    assert 28.0 < overflow["level"] < 32.0  # the recorded top, 30 cm with noise 0.2
    assert "overflow of 0 (level) at" in err


@pytest.mark.parametrize(
    ("value", "code", "says"),
    [("volume", 3, "its coordinates are level"), ("0,0", 2, "one coordinate"), ("3", 2, "0..0")],
)
def test_cli_refuses_an_overflow_it_cannot_place_in_one_line(cli, spilling, tmp_path, value, code, says):
    store = tmp_path / "store"
    got, out, err = cli(
        "train", "--data", spilling / "tank.h5", "--structure", "general", "--overflow", value, "--store", store
    )
    assert got == code, err
    assert out == ""
    assert len(err.strip().splitlines()) == 1
    assert says in err
    assert not (store / "objects").exists() or not any((store / "objects").rglob("*"))


@pytest.mark.slow
def test_a_tank_that_spills_is_followed_with_its_overflow_and_not_without(cli, spilling, tmp_path):
    """The same steps with and without --overflow, judged on a validation record of another pump
    signal against the noise-free levels: the gate holds the level at the rim."""
    errors = {}
    for flags in ((), ("--overflow", "level")):
        store = tmp_path / f"store{len(flags)}"
        code, out, err = cli(
            "train", "--data", spilling / "tank.h5", "--structure", "general", *flags, "--steps", "1500",
            "--store", store, "--name", "t",
        )  # fmt: skip
        assert code == 0, err
        code, out, err = cli(
            "rollout", "t", "--data", spilling / "tank_val.h5", "--store", store, "--against", "clean", "--json"
        )
        assert code == 0, err
        errors[flags] = json.loads(out.splitlines()[-1])["rollout_error"]
    assert errors[("--overflow", "level")] < 0.5 * errors[()], errors


def test_a_change_of_the_hidden_coordinate_carries_the_gate_with_it(x64):
    """z = t z' + d (t > 0) with a placed gate: the gate's level, width and shares change with it,
    and the measured coordinate's rollout is the same to rounding (standardise_hidden's change)."""
    from phctl.integrate import rk4_rollout

    model, _ = _hidden_start(1)
    gate = jnp.asarray([0.7, 0.0, 0.3, np.log(8.0)])  # the lower store's share 0.7, the level 0.3
    model = eqx.tree_at(lambda m: m.overflow_param, model, gate, is_leaf=lambda x: x is None)
    t, d = np.array([2.5]), np.array([-0.4])
    changed = hidden_changed(model, t, d)
    rng = np.random.default_rng(2)
    u = jnp.asarray(rng.normal(scale=2.0, size=(60, 1)))
    dts = jnp.full((60,), 0.1)
    x0 = jnp.asarray([0.2, 0.35])
    a = np.asarray(rk4_rollout(model.vector_field, x0, u, dts))
    b = np.asarray(rk4_rollout(changed.vector_field, jnp.asarray([0.2, (0.35 - d[0]) / t[0]]), u, dts))
    assert np.ptp(np.asarray([model.overflow_gate(x) for x in a])) > 0.5  # the gate opens and closes
    np.testing.assert_allclose(b[:, 0], a[:, 0], rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(b[:, 1], (a[:, 1] - d[0]) / t[0], rtol=1e-10, atol=1e-12)
    with pytest.raises(ValueError, match="orientation"):
        hidden_changed(model, -t, d)


def test_a_part_with_an_overflow_composes_skew_and_passive(x64):
    """Composition through C is unchanged: the composite's J is skew exactly and it is passive
    wherever the part's gate is open, shut or between."""
    from phctl.systems import Composite, SpringMassDamper, check_coupling

    part = _drawn(PHNN(PHNNConfig(3, 1, structure="general", overflow="1"), key=jax.random.PRNGKey(7)), 8)
    C = np.zeros((5, 5))
    C[2, 4], C[4, 2], C[0, 3], C[3, 0] = 0.7, -0.7, -0.2, 0.2
    check_coupling(C, (3, 2))
    composite = Composite([part, SpringMassDamper(1.0, 1.2, 0.5)], C)
    rng = np.random.default_rng(9)
    level = float(part.overflow_param[-2])  # pyright: ignore[reportOptionalSubscript]
    gates = []
    for offset in (-0.5, -0.05, 0.0, 0.05, 0.5):
        x = jnp.asarray(rng.normal(size=5)).at[1].set(level + offset)
        u = jnp.asarray(rng.normal(size=2))
        gates.append(float(part.overflow_gate(x[:3])))  # pyright: ignore[reportArgumentType]
        Jc = np.asarray(composite.structure(x))
        np.testing.assert_array_equal(Jc + Jc.T, 0.0)
        assert power_violation(composite, x, u) <= power_rounding(composite, x, u)
    assert min(gates) < 0.01
    assert max(gates) > 0.99

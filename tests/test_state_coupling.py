"""The state-dependent composition term: skew-symmetric with zero diagonal blocks for every x."""

import json
import shutil

import h5py
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from helpers import h5, power_rounding, power_violation
from helpers.models import load_composite

from phctl.coupling import chain_mask, free_entries
from phctl.io.models import encode_composite
from phctl.io.store import Store
from phctl.models import PHNN, PHNNConfig, StateCoupling
from phctl.systems import Composite


def random_term(dims, seed, mask=None):
    term = StateCoupling(sum(dims), free_entries(dims, mask), width=8, depth=2, key=jax.random.PRNGKey(seed))
    return term


def test_skew_and_zero_diagonal_blocks_at_random_states(x64):
    dims = (2, 4, 2)
    rng = np.random.default_rng(0)
    for seed in range(3):
        term = random_term(dims, seed)
        for x in rng.normal(size=(20, 8)) * 3:
            C = np.asarray(term.dense(jnp.asarray(x)))
            assert np.array_equal(C, -C.T)
            assert np.all(C[:2, :2] == 0)
            assert np.all(C[2:6, 2:6] == 0)
            assert np.all(C[6:, 6:] == 0)
            assert np.any(C != 0)
    chain = random_term((2, 2, 2), 1, chain_mask(3))
    C = np.asarray(chain.dense(jnp.ones(6)))
    assert np.all(C[:2, 4:] == 0)
    assert np.all(C[4:, :2] == 0)


@pytest.mark.slow
def test_composite_with_state_term_is_passive_and_round_trips(x64, tmp_path):
    subs = [PHNN(PHNNConfig(2, 1), key=jax.random.PRNGKey(i)) for i in range(2)]
    term = random_term((2, 2), 5)
    comp = Composite(subs, np.zeros((4, 4)), term)
    rng = np.random.default_rng(1)
    for _ in range(10):
        x, u = jnp.asarray(rng.normal(size=4)), jnp.asarray(rng.normal(size=2))
        assert power_violation(comp, x, u) <= power_rounding(comp, x, u)  # -h R h <= 0, up to rounding
        h = comp.grad_hamiltonian(x)
        dense = (comp.structure(x) - comp.dissipation(x)) @ h + comp.input_matrix(x) @ u
        np.testing.assert_allclose(comp.vector_field(x, u), dense, atol=1e-12)
    st = Store(tmp_path)
    from phctl.io.models import encode_phnn

    hashes = [st.put(encode_phnn(s, {})) for s in subs]
    with jax.enable_x64(False):
        digest = st.put(encode_composite(hashes, np.zeros((4, 4)), {}, term))
        back = load_composite(st, digest)
    x = jnp.asarray(rng.normal(size=4), jnp.float32)
    assert back.state_coupling is not None
    np.testing.assert_allclose(back.state_coupling.dense(x), term.dense(x.astype(jnp.float64)), atol=1e-6)


@pytest.mark.slow
def test_state_dependent_fit_is_standardised_on_data_far_from_order_one(cli, small_data, tmp_path):
    """On values in the hundreds C_phi(x) is fitted in units, which the store keeps; on the
    paper's data of order one (submodels without units) it is fitted as it always was."""
    d, store = small_data["dir"], tmp_path / "store"
    shutil.copytree(small_data["store"], store)  # the shared store stays as other tests expect it
    with h5py.File(d / "c.h5") as f, h5py.File(tmp_path / "big.h5", "w") as g:
        for key in f:
            if key == "states":
                g[key] = h5.array(f, key) * 100.0
            else:
                f.copy(key, g)
        g.attrs.update(f.attrs)
    for path, far in ((d / "c.h5", False), (tmp_path / "big.h5", True)):
        args = ("fit-coupling", "m1", "m2", "--data", path, "--state-dependent", "--steps", "5", "--store", store, "-q")
        code, out, err = cli(*args)
        assert code == 0, err
        assert ("C_phi(x) sees the composite state standardised" in err) is far, err
        term = load_composite(Store(store), out.split()[-1]).state_coupling
        assert term is not None
        assert (term.units is not None) is far
        if term.units is not None:
            with h5py.File(path) as f:
                states = h5.array(f, "states").reshape(-1, 4)
            np.testing.assert_allclose(term.units[1], states.std(0), rtol=1e-6)
            header = json.loads(cli("store", "show", out.split()[-1], "--store", store)[1])
            assert header["state_coupling"]["units"]["scale"] == list(term.units[1])

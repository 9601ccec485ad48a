"""assoc.gate_inflation_*: R inflated in the association tests only (nn / jcbb), never the update."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dslam.config import Config, ConfigError, config_from_dict, config_to_dict
from dslam.filter.build import build_model
from dslam.filter.model import make_gates
from dslam.filter.observe import make_observe
from dslam.filter.state import AMBIGUOUS, NEW, UPDATE
from dslam.models.measurement import make_measurement
from tests.helpers_sim import run_both, sim_config

INFL = {"assoc.gate_inflation_range_m": 0.5, "assoc.gate_inflation_bearing_deg": 3.0}


def _cfg(mode, **assoc):
    d = config_to_dict(Config())
    d["assoc"].update(mode=mode, **assoc)
    return config_from_dict(d)


@pytest.mark.parametrize("mode", ["known", "nn", "jcbb"])
def test_built_inflation_is_variances_and_off_with_the_known_association(mode):
    m = build_model(_cfg(mode, gate_inflation_range_m=0.5, gate_inflation_bearing_deg=2.0)).assoc
    if mode == "known":
        assert m.gate_inflation is None
    else:
        assert m.gate_inflation == pytest.approx((0.25, np.radians(2.0) ** 2), rel=1e-15)
    assert build_model(_cfg(mode)).assoc.gate_inflation is None  # default off
    with pytest.raises(ConfigError, match="gate_inflation_range_m"):
        _cfg(mode, gate_inflation_range_m=-1.0)


def _one(gate_inflation, gate, new_gate=1e6):
    """(run, args): one nn observation of the one mapped landmark, 1 m off in range (plain NIS
    1 / (0.02 + 0.01 + 0.01) = 25, inflated 1 / (0.04 + 0.25) = 3.4)."""
    meas = make_measurement(Config().sensor)
    N = 2
    D = 3 + 2 * N
    mean = jnp.zeros(D).at[3:5].set(jnp.asarray([5.0, 0.0]))
    P = jnp.diag(jnp.asarray([0.01, 0.01, 1e-4, 0.02, 0.02, 0.0, 0.0]))
    R = jnp.diag(jnp.asarray([0.1**2, np.radians(1.0) ** 2]))
    z = meas.predict_and_jacobians(mean[:3], mean[3:5])[0].at[0].add(1.0)
    active, ids = jnp.asarray([True, False]), jnp.asarray([-1, -1], jnp.int32)
    observe = make_observe(meas, "nn", gate_inflation=gate_inflation)

    def run(mean, P, z, R):
        return observe(
            mean, P, jnp.zeros(0), z, R, active, ids, jnp.asarray(True), jnp.int32(-1), make_gates(gate, new_gate)
        )

    return run, (mean, P, z, R)


@pytest.mark.slow  # three gradient compilations (measured ~20 s)
def test_inflation_changes_the_decision_and_nothing_else():
    """Plain NIS above the gate: ambiguous. Inflated below it: an update, and that update (mean,
    covariance, reported NIS and NLL) is the plain filter's update at a gate above its NIS."""
    run0, args = _one(None, 5.99)
    (_, _, _, _, _), out0 = run0(*args)
    assert int(out0.decision) == AMBIGUOUS and float(out0.nis) > 5.99
    run1, _ = _one((0.5**2, np.radians(3.0) ** 2), 5.99)
    (m1, P1, _, _, _), out1 = run1(*args)
    assert int(out1.decision) == UPDATE
    runw, _ = _one(None, 1e5)  # the plain filter updating the same observation
    (mw, Pw, _, _, _), outw = runw(*args)
    assert int(outw.decision) == UPDATE
    assert np.array_equal(np.asarray(m1), np.asarray(mw)) and np.array_equal(np.asarray(P1), np.asarray(Pw))
    assert float(out1.nis) == float(outw.nis) == float(out0.nis)  # the NIS with the filter's own R
    assert float(out1.innov_nll) == float(outw.innov_nll)

    # gradients flow through the update it selects, equal to the plain filter's, and finite
    def loss(run):
        return lambda *a: jnp.sum(run(*a)[0][0] ** 2) + jnp.sum(run(*a)[0][1]) + run(*a)[1].innov_nll

    g1 = jax.grad(loss(run1), argnums=(0, 1, 2, 3))(*args)
    gw = jax.grad(loss(runw), argnums=(0, 1, 2, 3))(*args)
    for a, b in zip(g1, gw):
        assert np.all(np.isfinite(np.asarray(a))) and np.allclose(np.asarray(a), np.asarray(b), rtol=1e-12, atol=0)


def test_inflation_keeps_a_far_observation_new():
    """Far outside the inflated new-landmark gate an observation still becomes a landmark; nearer,
    one that is new to the plain test is ambiguous to the inflated one (2 m off in range: plain
    NIS 4 / 0.04 = 100, inflated 4 / 0.29 = 13.8, new gate 40)."""
    infl = (0.5**2, np.radians(3.0) ** 2)
    run, (mean, P, z, R) = _one(infl, 5.99, new_gate=40.0)
    (_, _, _, active, _), out = run(mean, P, z.at[0].add(20.0), R)
    assert int(out.decision) == NEW and bool(active[1])
    run0, _ = _one(None, 5.99, new_gate=40.0)
    assert int(run0(mean, P, z.at[0].add(1.0), R)[1].decision) == NEW
    assert int(run(mean, P, z.at[0].add(1.0), R)[1].decision) == AMBIGUOUS


@pytest.mark.slow  # measured 14-26 s
@pytest.mark.parametrize("mode", ["nn", "jcbb"])
def test_inflation_matches_numpy_reference(mode):
    """The scan and the float64 NumPy reference take the same decisions with the inflation, and
    agree to rounding; the inflation changes some decisions on this run."""
    kw = {"sim.clutter_per_frame": 0.2, "sim.twin_beacons_m": 1.0}
    cfg = sim_config("ackermann", mode, duration=10.0, capacity=40, **kw, **INFL)
    res, ref, seq = run_both(cfg)
    dec = np.asarray(res.out.decision)
    assert (dec == ref["decision"]).all() and (np.asarray(res.out.slot) == ref["slot"]).all()
    assert (dec == UPDATE).sum() > 50
    np.testing.assert_allclose(np.asarray(res.out.pose), ref["pose"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.asarray(res.final.cov), ref["cov"], rtol=0, atol=1e-10)
    np.testing.assert_allclose(np.asarray(res.out.nis), ref["nis"], rtol=1e-9, atol=1e-12)
    plain, _, _ = run_both(sim_config("ackermann", mode, duration=10.0, capacity=40, **kw), seq=seq)
    assert (np.asarray(plain.out.decision) != dec).any()

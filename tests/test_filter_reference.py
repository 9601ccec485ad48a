"""The JAX filter equals the float64 NumPy reference on simulated sequences."""

import numpy as np
import pytest

from helpers_sim import rel_err, run_both, sim_config


@pytest.mark.parametrize("model", ["ackermann", "unicycle", "se2"])
@pytest.mark.parametrize("mode", ["known", "nn"])
def test_jax_matches_numpy_reference(model, mode):
    cfg = sim_config(model, mode, duration=25.0)
    res, ref, seq = run_both(cfg)
    dec = np.asarray(res.out.decision)
    assert (dec == ref["decision"]).all()
    assert (dec == 1).sum() > 100, "the sequence must exercise updates"
    assert rel_err(res.out.pose[:, :2], ref["pose"][:, :2]) <= 1e-9
    assert np.max(np.abs(np.asarray(res.out.pose[:, 2]) - ref["pose"][:, 2])) <= 1e-9
    assert rel_err(res.out.pose_cov, ref["pose_cov"]) <= 1e-9
    assert rel_err(res.final.mean, ref["mean"]) <= 1e-9
    assert rel_err(res.final.cov, ref["cov"]) <= 1e-9
    assert (np.asarray(res.final.active) == ref["active"]).all()
    assert (np.asarray(res.final.ids) == ref["ids"]).all()
    assert rel_err(res.out.nis, ref["nis"]) <= 1e-9
    assert rel_err(res.out.innov_nll, ref["innov_nll"]) <= 1e-9
    assert (np.asarray(res.out.slot) == ref["slot"]).all()


def test_grouped_and_flat_scans_agree():
    cfg = sim_config("ackermann", "nn", duration=15.0)
    g, ref, seq = run_both(cfg, grouped=True)
    f, _, _ = run_both(cfg, grouped=False, seq=seq)
    assert np.max(np.abs(np.asarray(g.out.pose) - np.asarray(f.out.pose))) < 1e-12
    assert np.max(np.abs(np.asarray(g.final.cov) - np.asarray(f.final.cov))) < 1e-14
    assert (np.asarray(g.out.decision) == np.asarray(f.out.decision)).all()


def test_reference_detects_a_wrong_filter():
    """Sanity of the comparison itself: a perturbed noise level must not match."""
    cfg = sim_config("ackermann", "known", duration=10.0)
    res, ref, seq = run_both(cfg)
    cfg2 = sim_config("ackermann", "known", duration=10.0, **{"noise.range_std_m": 0.11})
    res2, _, _ = run_both(cfg2, seq=seq)
    assert rel_err(res2.final.cov, ref["cov"]) > 1e-6

"""The JAX filter equals the float64 NumPy reference on simulated sequences."""

import dataclasses

import numpy as np
import pytest

from helpers_sim import assert_close, rel_err, run_both, sim_config


def _assert_matches_reference(res, ref):
    """The JAX run equals the NumPy reference's entry by entry (:func:`assert_close`:
    1e-9 relative): decisions, poses, covariances, map, innovations, NIS, NLL."""
    dec = np.asarray(res.out.decision)
    assert (dec == ref["decision"]).all()
    assert (dec == 1).sum() > 100, "the sequence must exercise updates"
    assert_close(res.out.pose[:, :2], ref["pose"][:, :2], "pose x, y")
    assert np.max(np.abs(np.asarray(res.out.pose[:, 2]) - ref["pose"][:, 2])) <= 1e-9
    assert_close(res.out.pose_cov, ref["pose_cov"], "pose_cov")
    assert_close(res.final.mean, ref["mean"], "final mean")
    assert_close(res.final.cov, ref["cov"], "final cov")
    assert (np.asarray(res.final.active) == ref["active"]).all()
    assert (np.asarray(res.final.ids) == ref["ids"]).all()
    assert_close(res.out.innov, ref["innov"], "innov")
    assert_close(res.out.nis, ref["nis"], "nis")
    assert_close(res.out.innov_nll, ref["innov_nll"], "innov_nll")
    assert (np.asarray(res.out.slot) == ref["slot"]).all()
    assert ((np.asarray(res.out.iterated) > 0) == ref["iterated"]).all()


@pytest.mark.parametrize("model", ["ackermann", "unicycle", "se2"])
@pytest.mark.parametrize("mode", ["known", "nn"])
def test_jax_matches_numpy_reference(model, mode):
    cfg = sim_config(model, mode, duration=25.0)
    res, ref, seq = run_both(cfg)
    _assert_matches_reference(res, ref)


@pytest.mark.slow  # fast tier, cold compilation cache: 10-25 s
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


@pytest.mark.parametrize("model", ["ackermann", "unicycle", "se2"])
@pytest.mark.parametrize("mode", ["known", "nn"])
def test_fej_matches_numpy_reference(model, mode):
    """filter.fej: the first-estimates Jacobian EKF equals the NumPy reference's FEJ."""
    cfg = sim_config(model, mode, duration=20.0, **{"filter.fej": True})
    res, ref, seq = run_both(cfg)
    _assert_matches_reference(res, ref)
    # ... and it is a different filter from the standard EKF on the same data
    std, _, _ = run_both(sim_config(model, mode, duration=20.0), seq=seq)
    assert rel_err(res.final.cov, std.final.cov) > 1e-4


@pytest.mark.slow  # fast tier, cold compilation cache: 10-25 s
def test_fej_gains_no_spurious_heading_information():
    """Range-bearing measurements of landmarks that the filter itself mapped say
    nothing about the global frame (a rotation and a translation of everything is
    unobservable), so a consistent filter's heading variance never falls below its
    initial one: the least variance over the unobservable directions [t; 1] is
    1 / min_t [t; 1]^T P0^-1 [t; 1] = P0[2, 2]. The standard EKF breaks this (its
    linearisation points disagree, so it 'observes' the global heading); FEJ keeps it."""
    over = {"noise.init_std": [0.05, 0.05, 5.0], "sim.init_std": [0.05, 0.05, 5.0]}
    fej, _, seq = run_both(sim_config("ackermann", "known", duration=40.0, **over, **{"filter.fej": True}))
    std, _, _ = run_both(sim_config("ackermann", "known", duration=40.0, **over), seq=seq)
    bound = np.deg2rad(5.0) ** 2
    v_fej = np.asarray(fej.out.pose_cov[:, 2, 2])
    v_std = np.asarray(std.out.pose_cov[:, 2, 2])
    assert (np.asarray(fej.out.decision) == 1).sum() > 500  # many updates, on 15+ landmarks
    assert v_std.min() < 0.25 * bound, (v_std.min(), bound)  # measured: (1.25 deg)^2 vs (5 deg)^2
    assert v_fej.min() >= (1.0 - 1e-6) * bound, (v_fej.min(), bound)


@pytest.mark.slow  # fast tier, cold compilation cache: 10-25 s
def test_fej_state_carried_across_windows_equals_one_run():
    """The first estimates travel in the state (SlamState.fe): a run continued from an
    earlier run's final state (training windows with train.carry_state) equals one run."""
    import jax
    import jax.numpy as jnp

    from dslam.data.sim import simulate
    from dslam.experiments.run import to_jax_steps
    from dslam.filter.build import build_model
    from dslam.filter.scan import run_filter

    cfg = sim_config("unicycle", "nn", duration=15.0, **{"filter.fej": True})
    seq = simulate(cfg)
    model = build_model(cfg)
    T = seq.steps.num_steps
    a = T // 2
    run = jax.jit(lambda m, s, p, s0: run_filter(m, s, p, state0=s0))
    pose0 = jnp.asarray(seq.pose0)
    whole = run(model, to_jax_steps(seq.steps, jnp.float64), pose0, None)
    first = run(model, to_jax_steps(seq.steps.slice(0, a), jnp.float64), pose0, None)
    second = run(model, to_jax_steps(seq.steps.slice(a, T), jnp.float64), pose0, first.final)
    assert first.final.fe.shape == first.final.mean.shape
    np.testing.assert_allclose(second.out.pose, whole.out.pose[a:], rtol=0, atol=1e-12)
    np.testing.assert_allclose(second.final.cov, whole.final.cov, rtol=0, atol=1e-12)
    # restarting with the first estimates reset to the mean is a different filter
    reset = run(
        model, to_jax_steps(seq.steps.slice(a, T), jnp.float64), pose0, first.final._replace(fe=first.final.mean)
    )
    assert float(jnp.abs(reset.final.cov - whole.final.cov).max()) > 1e-9


@pytest.mark.parametrize("model", ["ackermann", "unicycle", "se2"])
def test_iterated_ekf_matches_numpy_reference(model):
    """filter.iterations = 3: the iterated EKF (JAX: on the update's 5 entries; NumPy: on
    the whole state) matches the reference, and differs from the EKF."""
    cfg = sim_config(model, "nn", duration=20.0, **{"filter.iterations": 3})
    res, ref, seq = run_both(cfg)
    _assert_matches_reference(res, ref)
    std, _, _ = run_both(sim_config(model, "nn", duration=20.0), seq=seq)
    assert rel_err(res.final.mean, std.final.mean) > 1e-9
    assert ((np.asarray(res.out.iterated) > 0) == (np.asarray(res.out.decision) == 1)).all()  # every update
    assert int(np.asarray(std.out.iterated).sum()) == 0


def test_iterated_ekf_and_fej_exclude_each_other():
    from dslam.config import ConfigError
    from dslam.filter.build import build_model

    with pytest.raises(ConfigError, match="filter.iterations = 3 with filter.fej"):
        build_model(sim_config("unicycle", "nn", **{"filter.iterations": 3, "filter.fej": True}))


@pytest.mark.parametrize(
    "model,mode,known_too",
    [("unicycle", "known", True), ("ackermann", "nn", True), ("se2", "nn", True), ("se2", "jcbb", False)],
)
def test_deferred_initialisation_matches_numpy_reference(model, mode, known_too):
    """assoc.defer_new: the deferral decisions (and so everything after them) equal the
    NumPy reference's, which takes the relative heading variance by a dense solve. A small
    factor makes the simulator defer often; both decisions must occur."""
    cfg = sim_config(model, mode, duration=20.0, **{"assoc.defer_new": 0.01, "assoc.defer_new_known": known_too})
    res, ref, seq = run_both(cfg)
    _assert_matches_reference(res, ref)
    dec = np.asarray(res.out.decision)
    assert (dec == 6).sum() >= 20 and (dec == 2).sum() >= 10, ((dec == 6).sum(), (dec == 2).sum())
    std, _, _ = run_both(sim_config(model, mode, duration=20.0), seq=seq)
    assert (np.asarray(std.out.decision) == 6).sum() == 0  # off by default


def test_deferral_off_with_the_known_association_matches_numpy_reference():
    """assoc.defer_new_known false with assoc.mode known: no deferral, in the scan and in the
    NumPy reference (given the same effective setting), and the run is the one without deferral."""
    kw = {"assoc.defer_new": 0.01, "assoc.defer_new_known": False}
    res, ref, seq = run_both(sim_config("unicycle", "known", duration=20.0, **kw))
    _assert_matches_reference(res, ref)
    assert (np.asarray(res.out.decision) == 6).sum() == 0
    std, _, _ = run_both(sim_config("unicycle", "known", duration=20.0), seq=seq)
    assert np.array_equal(np.asarray(std.out.decision), np.asarray(res.out.decision))
    assert np.array_equal(np.asarray(std.out.pose), np.asarray(res.out.pose))


def _with_stream_covariances(cfg, seed: int = 0):
    """The simulator sequence of ``cfg`` carrying per-step control covariances and
    per-observation measurement covariances (as Victoria Park's graph does), each the
    config's noise times a random factor in [0.5, 2] with a correlation of -0.3..0.3, and
    a model whose stream-covariance scales are not 1."""
    import equinox as eqx
    import jax.numpy as jnp

    from dslam.data.sim import simulate
    from dslam.filter.build import build_model

    seq = simulate(cfg)
    model = build_model(cfg)
    rng = np.random.default_rng(seed)
    T, U = seq.steps.u.shape
    M = seq.steps.z.shape[1]

    def spd(base_std, n_lead):
        sd = base_std * np.sqrt(rng.uniform(0.5, 2.0, n_lead + (base_std.size,)))
        cov = sd[..., :, None] * sd[..., None, :]
        rho = rng.uniform(-0.3, 0.3, n_lead)
        off = ~np.eye(base_std.size, dtype=bool)
        return np.where(off, cov * rho[..., None, None], cov)

    u_std = np.sqrt(np.diag(np.asarray(model.noise.control_cov(), np.float64)))
    z_std = np.sqrt(np.diag(np.asarray(model.noise.meas_cov(), np.float64)))
    steps = seq.steps._replace(u_cov=spd(u_std, (T,)), z_cov=spd(z_std, (T, M)))
    model = eqx.tree_at(
        lambda m: (m.noise.log_control_scale, m.noise.log_meas_scale),
        model,
        (jnp.log(jnp.asarray(np.linspace(0.8, 1.3, U))), jnp.log(jnp.asarray([1.2, 0.9]))),
    )
    return dataclasses.replace(seq, steps=steps), model


@pytest.mark.parametrize("model,mode", [("ackermann", "nn"), ("se2", "known")])
def test_stream_covariances_match_numpy_reference(model, mode):
    """Stream-supplied covariances (``Steps.u_cov`` / ``z_cov``, scaled by the noise's
    ``log_control_scale`` / ``log_meas_scale``): the JAX filter equals the reference, and
    the covariances are really used (the run differs from the config's fixed noise)."""
    cfg = sim_config(model, mode, duration=20.0)
    seq, m = _with_stream_covariances(cfg)
    res, ref, _ = run_both(cfg, seq=seq, model=m)
    _assert_matches_reference(res, ref)
    plain, _, _ = run_both(cfg, seq=dataclasses.replace(seq, steps=seq.steps._replace(u_cov=None, z_cov=None)))
    assert rel_err(res.final.cov, plain.final.cov) > 1e-3

"""Training losses (dslam.learn.losses): values and gradients through the filter.

Every loss term's gradient with respect to every trainable parameter (noise, the
affine terms, the MLP residuals, the heteroscedastic nets, the lag, the range-bearing
polynomial; the scales of stream-supplied covariances on a window that has them) matches
central finite differences on a short window, leaf by leaf (float64, known association so
that no discrete decision flips).
"""

from __future__ import annotations

import math

import jax


import equinox as eqx  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from dslam.config import load_config  # noqa: E402
from dslam.filter.build import build_model  # noqa: E402
from dslam.filter.scan import run_filter  # noqa: E402
from dslam.filter.state import DEFERRED, UPDATE, FilterResult, SlamState, StepOutputs  # noqa: E402
from dslam.learn import losses as L  # noqa: E402
from dslam.learn.correction import input_scales, make_correction  # noqa: E402
from dslam.learn.train import load_spec, to_jax_steps, to_jax_truth, trainable_spec  # noqa: E402
from dslam.learn.windows import truth_arrays  # noqa: E402

WINDOW = 160


def _stream_covariances(seq, noise, seed=0):
    """``seq`` with per-step control and per-observation measurement covariances (the noise's
    own times a random factor in [0.5, 2], as Victoria Park's graph supplies them)."""
    import dataclasses

    rng = np.random.default_rng(seed)
    T, U = seq.steps.u.shape
    M = seq.steps.z.shape[1]
    u_var = np.diag(np.asarray(noise.control_cov(), np.float64))
    z_var = np.diag(np.asarray(noise.meas_cov(), np.float64))
    u_cov = np.einsum("tu,uv->tuv", rng.uniform(0.5, 2.0, (T, U)) * u_var, np.eye(U))
    z_cov = np.einsum("tmu,uv->tmuv", rng.uniform(0.5, 2.0, (T, M, 2)) * z_var, np.eye(2))
    return dataclasses.replace(seq, steps=seq.steps._replace(u_cov=u_cov, z_cov=z_cov))


def _problem(extra=(), stream_cov=False):
    cfg = load_config(
        "configs/sim.yaml",
        [
            "sim.duration_s=10",
            "filter.capacity=16",
            "assoc.mode=known",
            "sim.steer_bias_deg=1.0",
            "noise.init_std=[0.1, 0.1, 2.0]",
            "noise.pose_std=[0.02, 0.02, 0.2]",
            "net.motion=true",
            "net.measurement=true",
            "net.hetero=true",
            "net.lag=true",
            "net.residual=true",
            "net.range_bearing=2",
            "net.width=4",
            "net.depth=1",
            "net.learn_noise=true",
            *extra,
        ],
    )
    seq = load_spec(cfg, "sim")
    if stream_cov:
        seq = _stream_covariances(seq, build_model(cfg).noise)
    corr = make_correction(cfg, input_scales([seq]), jax.random.PRNGKey(1))
    model = build_model(cfg, correction=corr)
    spec = trainable_spec(model, True)
    trainable, static = eqx.partition(model, spec)
    # move every parameter off its (identity) initial value so that every path has a gradient
    leaves, tdef = jax.tree_util.tree_flatten(trainable)
    keys = jax.random.split(jax.random.PRNGKey(7), len(leaves))
    leaves = [x + 0.05 * jax.random.normal(k, x.shape, x.dtype) for x, k in zip(leaves, keys)]
    trainable = jax.tree_util.tree_unflatten(tdef, leaves)
    steps = to_jax_steps(seq.steps.slice(0, WINDOW), jnp.float64)
    truth = to_jax_truth(truth_arrays(seq, len(seq.truth.landmarks), 0, WINDOW), jnp.float64)
    pose0 = jnp.asarray(seq.pose0)

    def loss(tr, w):
        res = run_filter(eqx.combine(tr, static), steps, pose0, chunk=8)
        m = L.means(L.loss_terms(res, truth, "known"))
        return sum(w[i] * m[k] for i, k in enumerate(L.TERMS))

    return dict(
        trainable=trainable,
        loss=eqx.filter_jit(loss),
        grad=eqx.filter_jit(eqx.filter_grad(loss)),
        steps=steps,
        truth=truth,
        static=static,
        pose0=pose0,
    )


@pytest.fixture(scope="module")
def problem():
    return _problem()


@pytest.fixture(scope="module")
def problem_stream_cov():
    """The same with stream-supplied covariances (``Steps.u_cov`` / ``z_cov``): the noise's
    ``log_control_scale`` / ``log_meas_scale`` then scale them, and have a gradient (without
    them those two leaves do not enter the filter at all)."""
    return _problem(stream_cov=True)


@pytest.fixture(scope="module")
def problem_fej():
    """The same with the first-estimates Jacobian EKF (filter.fej): its linearisation
    points (the propagated pose, the landmarks' first estimates) are functions of the
    parameters too, and the gradient must follow them."""
    return _problem(["filter.fej=true"])


def _direction(tr, seed):
    leaves, tdef = jax.tree_util.tree_flatten(tr)
    keys = jax.random.split(jax.random.PRNGKey(seed), len(leaves))
    v = [jax.random.normal(k, x.shape, x.dtype) for x, k in zip(leaves, keys)]
    n = math.sqrt(sum(float(jnp.sum(a**2)) for a in v))
    return jax.tree_util.tree_unflatten(tdef, [a / n for a in v])


def _dot(a, b):
    return sum(float(jnp.sum(x * y)) for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)))


def _axpy(tr, v, eps):
    return jax.tree_util.tree_map(lambda x, d: x + eps * d, tr, v)


def _leaf_direction(tr, i, seed):
    """A unit random direction that moves only leaf ``i`` of ``tr``."""
    leaves, tdef = jax.tree_util.tree_flatten(tr)
    v = [jnp.zeros_like(x) for x in leaves]
    d = jax.random.normal(jax.random.PRNGKey(seed), leaves[i].shape, leaves[i].dtype)
    v[i] = d / jnp.sqrt(jnp.sum(d**2))
    return jax.tree_util.tree_unflatten(tdef, v)


def _check_fd(problem, term):
    """Central differences against the gradient: along two random directions through every
    leaf at once, then along a random direction in each leaf on its own, each to 1e-5 of that
    leaf's own directional derivative (plus 1e-8 (1 + |loss|) for the differences' rounding),
    so that a wrong or missing gradient of one small leaf cannot hide under the others."""
    tr = problem["trainable"]
    w = jnp.zeros(len(L.TERMS)).at[L.TERMS.index(term)].set(1.0)
    value = float(problem["loss"](tr, w))
    assert np.isfinite(value)
    g = problem["grad"](tr, w)
    gl = jax.tree_util.tree_leaves(g)
    assert all(bool(jnp.all(jnp.isfinite(x))) for x in gl)
    assert sum(float(jnp.sum(x**2)) for x in gl) > 0.0
    eps = 1e-5

    def fd(v):
        return (float(problem["loss"](_axpy(tr, v, eps), w)) - float(problem["loss"](_axpy(tr, v, -eps), w))) / (
            2 * eps
        )

    for seed in (0, 1):
        v = _direction(tr, seed)
        dd, f = _dot(g, v), fd(v)
        assert abs(dd - f) <= 1e-5 * max(abs(dd), 1e-8), (term, seed, dd, f)
    paths = [jax.tree_util.keystr(k) for k, _ in jax.tree_util.tree_flatten_with_path(tr)[0]]
    for i, path in enumerate(paths):
        v = _leaf_direction(tr, i, 100 + i)
        dd, f = _dot(g, v), fd(v)
        assert abs(dd - f) <= 1e-5 * abs(dd) + 1e-8 * (1.0 + abs(value)), (term, path, dd, f)


@pytest.fixture(scope="module")
def problem_iekf():
    """The same with the iterated EKF (filter.iterations = 3): the gradient goes through
    the relinearisations."""
    return _problem(["filter.iterations=3"])


@pytest.fixture(scope="module")
def problem_defer():
    """The same with deferred landmark initialisation (assoc.defer_new; a small factor, so
    that the window defers): a deferred observation changes nothing and has no gradient."""
    return _problem(["assoc.defer_new=0.01"])


@pytest.mark.slow  # fast tier: pytest -m 'not slow' (measured >= 13 s)
@pytest.mark.parametrize("term", ["pose", "nll"])
def test_deferred_initialisation_loss_gradient_matches_finite_differences(problem_defer, term):
    p = problem_defer
    res = eqx.filter_jit(run_filter)(eqx.combine(p["trainable"], p["static"]), p["steps"], p["pose0"])
    assert int(jnp.sum(res.out.decision == DEFERRED)) > 0
    _check_fd(p, term)


@pytest.fixture(scope="module")
def problem_iterate_when():
    """The same with the FEJ filter iterating only its poorly linearised updates
    (filter.iterate_when; a small factor, so that the window has both kinds)."""
    return _problem(["filter.fej=true", "filter.iterations=3", "filter.iterate_when=0.01"])


@pytest.mark.slow  # fast tier: pytest -m 'not slow' (measured >= 13 s)
@pytest.mark.parametrize("term", ["pose", "nll"])
def test_adaptive_iteration_loss_gradient_matches_finite_differences(problem_iterate_when, term):
    p = problem_iterate_when
    res = eqx.filter_jit(run_filter)(eqx.combine(p["trainable"], p["static"]), p["steps"], p["pose0"])
    n_it, n_upd = int(jnp.sum(res.out.iterated)), int(jnp.sum(res.out.decision == UPDATE))
    assert 0 < n_it < n_upd, (n_it, n_upd)  # the window has both kinds of update
    _check_fd(p, term)


@pytest.mark.slow  # fast tier: pytest -m 'not slow' (measured >= 13 s)
@pytest.mark.parametrize("term", L.TERMS)
def test_loss_gradient_matches_finite_differences(problem, term):
    _check_fd(problem, term)


@pytest.mark.slow  # fast tier: pytest -m 'not slow' (measured >= 13 s)
@pytest.mark.parametrize("term", ["pose", "nll", "innovation_nll"])
def test_stream_covariance_loss_gradient_matches_finite_differences(problem_stream_cov, term):
    _check_fd(problem_stream_cov, term)
    g = problem_stream_cov["grad"](
        problem_stream_cov["trainable"], jnp.zeros(len(L.TERMS)).at[L.TERMS.index(term)].set(1.0)
    )
    for name in ("log_control_scale", "log_meas_scale"):
        assert float(jnp.min(jnp.abs(getattr(g.noise, name)))) > 0, (term, name)


@pytest.mark.slow  # fast tier: pytest -m 'not slow' (measured >= 13 s)
@pytest.mark.parametrize("term", ["pose", "nll", "innovation_nll"])
def test_fej_loss_gradient_matches_finite_differences(problem_fej, term):
    _check_fd(problem_fej, term)


def test_every_parameter_group_gets_a_gradient(problem):
    """Per leaf, for the pose loss and for the innovation NLL on their own: each reaches the
    noise, the affine terms, every MLP and the lag."""
    tr = problem["trainable"]
    assert L.TERMS[0] == "pose" and L.TERMS[4] == "innovation_nll"
    for term in (0, 4):
        g = problem["grad"](tr, jnp.zeros(len(L.TERMS)).at[term].set(1.0))
        c = g.correction
        for name in ("u_gain", "u_offset", "log_tau", "z_gain", "z_offset", "z_rb"):
            assert float(jnp.max(jnp.abs(getattr(c, name)))) > 0, (L.TERMS[term], name)
        for name in ("u_net", "z_net", "q_net", "r_net"):
            assert float(jnp.max(jnp.abs(getattr(c, name).layers[0].weight))) > 0, (L.TERMS[term], name)
        assert float(jnp.max(jnp.abs(g.noise.log_control_std))) > 0, L.TERMS[term]
        assert float(jnp.max(jnp.abs(g.noise.log_meas_std))) > 0, L.TERMS[term]


def _result(pose, pose_cov, final_mean, active, ids, decision=None, nll=None):
    T = pose.shape[0]
    decision = jnp.zeros((T, 1), jnp.int32) if decision is None else decision
    nll = jnp.zeros((T, 1)) if nll is None else nll
    out = StepOutputs(
        pose=pose,
        pose_cov=pose_cov,
        innov=jnp.zeros((T, 1, 2)),
        nis=jnp.zeros((T, 1)),
        innov_nll=nll,
        decision=decision,
        slot=-jnp.ones((T, 1), jnp.int32),
        cov=jnp.zeros((T, 0)),
    )
    N = active.shape[0]
    final = SlamState(final_mean, jnp.eye(3 + 2 * N), active, ids)
    return FilterResult(final, out, ())


def test_loss_values_by_hand():
    pose = jnp.array([[1.0, 0.0, 0.1], [2.0, 1.0, math.pi - 0.05], [0.0, 0.0, 0.0]])
    tpose = jnp.array([[0.0, 0.0, 0.0], [2.0, 0.0, -math.pi + 0.05], [5.0, 5.0, 1.0]])
    truth = L.Truth(
        tpose,
        jnp.array([True, True, False]),
        jnp.array([True, False, True]),
        jnp.array([[1.0, 1.0], [3.0, 0.0]]),
        jnp.array([7, 9], jnp.int32),
        jnp.array([True, True]),
        jnp.array([True, True, True]),
    )
    # map: slot 0 = id 9 at (3, 1), slot 1 = id 4 (not in the truth), slot 2 inactive
    mean = jnp.concatenate([jnp.zeros(3), jnp.array([3.0, 1.0, 1.0, 1.5, 0.0, 0.0])])
    res = _result(
        pose,
        jnp.broadcast_to(jnp.eye(3), (3, 3, 3)),
        mean,
        jnp.array([True, True, False]),
        jnp.array([9, 4, -1], jnp.int32),
        decision=jnp.array([[1], [0], [1]], jnp.int32),
        nll=jnp.array([[2.0], [5.0], [4.0]]),
    )
    t = L.loss_terms(res, truth, "known")
    assert float(t["pose"][0]) == pytest.approx(1.0 + 1.0) and float(t["pose"][1]) == 2
    assert float(t["heading"][0]) == pytest.approx(0.01) and float(t["heading"][1]) == 1  # heading only at step 0
    assert float(t["landmark"][0]) == pytest.approx(1.0) and float(t["landmark"][1]) == 1  # id 9 only
    assert float(t["innovation_nll"][0]) == pytest.approx(6.0) and float(t["innovation_nll"][1]) == 2
    # the innovation NLL counts only the steps of obs_mask (a validation segment's own)
    t2 = L.loss_terms(res, truth._replace(obs_mask=jnp.array([False, True, True])), "known")
    assert float(t2["innovation_nll"][0]) == pytest.approx(4.0) and float(t2["innovation_nll"][1]) == 1
    # NLL: step 0 3-D, step 1 2-D (no heading truth), unit covariance (+ jitter)
    j = 1.0 + L.NLL_JITTER
    n0 = 0.5 * ((1 + 0.01) / j + 3 * math.log(j) + 3 * L.LOG_2PI)
    n1 = 0.5 * (1.0 / j + 2 * math.log(j) + 2 * L.LOG_2PI)
    assert float(t["nll"][0]) == pytest.approx(n0 + n1, rel=1e-12)
    # with step 1's heading known: its error wraps through pi (pi - 0.05 against -pi + 0.05: 0.1 rad)
    t3 = L.loss_terms(res, truth._replace(heading_mask=jnp.array([True, True, True])), "known")
    assert float(t3["heading"][0]) == pytest.approx(0.02) and float(t3["heading"][1]) == 2
    assert float(t3["nll"][0]) == pytest.approx(2 * n0, rel=1e-12)  # step 1: 3-D, errors (0, 1, 0.1)
    # NN association: every active slot to its nearest true landmark
    tn = L.landmark_term(res.final, truth, "nn")
    assert float(tn[0]) == pytest.approx(1.0 + 0.25) and float(tn[1]) == 2
    total, parts = L.combine(t, load_config(None, ["loss.pose=2", "loss.heading=0"]).loss)
    assert float(total) == pytest.approx(2 * 1.0)
    assert float(parts["innovation_nll"]) == pytest.approx(3.0)


@pytest.mark.slow  # fast tier: pytest -m 'not slow' (measured >= 13 s)
@pytest.mark.parametrize("term", ["pose", "nll"])
def test_iterated_ekf_loss_gradient_matches_finite_differences(problem_iekf, term):
    _check_fd(problem_iekf, term)


@pytest.mark.parametrize("k", [1, 2, 3, 4])
def test_gauss_nll_written_out_equals_the_lapack_cholesky(k):
    """_gauss_nll (the Cholesky written out entry by entry) equals NumPy's Gaussian NLL and
    the LAPACK-based formula it replaced, in value and gradient, on random covariances
    from near-singular to well conditioned."""
    rng = np.random.default_rng(k)
    A = rng.normal(size=(64, k, k))
    P = A @ np.swapaxes(A, 1, 2) + np.logspace(-8, 1, 64)[:, None, None] * np.eye(k)
    e = rng.normal(size=(64, k))
    want = np.array([0.5 * (x @ np.linalg.solve(S, x) + np.linalg.slogdet(S)[1] + k * L.LOG_2PI) for x, S in zip(e, P)])
    got = np.asarray(L._gauss_nll(jnp.asarray(e), jnp.asarray(P)))
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9)
    # the leading m components from the same factorisation: the NLL under the leading block
    y, log_d = L._whiten(jnp.asarray(e), jnp.asarray(P))
    for m in range(1, k):
        lead = np.array(
            [
                0.5 * (x[:m] @ np.linalg.solve(S[:m, :m], x[:m]) + np.linalg.slogdet(S[:m, :m])[1] + m * L.LOG_2PI)
                for x, S in zip(e, P)
            ]
        )
        np.testing.assert_allclose(np.asarray(L._nll_of(y, log_d, m)), lead, rtol=1e-9, atol=1e-9)

    def lapack(e, P):
        C = jnp.linalg.cholesky(P)
        y = jax.scipy.linalg.solve_triangular(C, e[..., None], lower=True)[..., 0]
        return 0.5 * (jnp.sum(y**2, -1) + 2 * jnp.sum(jnp.log(jnp.diagonal(C, axis1=-2, axis2=-1)), -1) + k * L.LOG_2PI)

    well = slice(32, None)  # gradients where the conditioning allows 1e-9
    f_new = lambda e, P: jnp.sum(L._gauss_nll(e, P))  # noqa: E731
    f_old = lambda e, P: jnp.sum(lapack(e, P))  # noqa: E731
    for arg in (0, 1):
        g_new = jax.grad(f_new, arg)(jnp.asarray(e[well]), jnp.asarray(P[well]))
        g_old = jax.grad(f_old, arg)(jnp.asarray(e[well]), jnp.asarray(P[well]))
        if arg == 1:  # the written-out factor reads the lower triangle only: compare symmetrised
            g_new, g_old = (g + jnp.swapaxes(g, -1, -2) for g in (g_new, g_old))
        np.testing.assert_allclose(np.asarray(g_new), np.asarray(g_old), rtol=1e-8, atol=1e-10)


@pytest.mark.slow  # fast tier, cold compilation cache: 10-25 s
def test_training_step_calls_no_lapack_except_the_deferral_cholesky():
    """The deadlock of the README's Known problems: LAPACK kernels that split their batch
    over XLA's CPU thread pool, two at a time. The losses call none; the only LAPACK call
    left in a training step is deferral's Cholesky in the forward filter (no gradient)."""
    import re

    for extra, allowed in (((), set()), (("assoc.defer_new=1.0",), {"lapack_dpotrf_ffi"})):
        p = _problem(list(extra))
        w = jnp.ones(len(L.TERMS))
        hlo = (
            jax.jit(lambda tr: eqx.filter_grad(lambda t: p["loss"].__wrapped__(t, w))(tr))
            .lower(p["trainable"])
            .as_text()
        )
        calls = set(re.findall(r'custom_call_target\s*=\s*"([^"]+)"', hlo)) | set(
            re.findall(r"stablehlo\.custom_call @(\w+)", hlo)
        )
        lapack = {c for c in calls if "lapack" in c or "potrf" in c or "trsm" in c or "getrf" in c}
        assert lapack == allowed, (extra, sorted(calls))


def test_robust_innovation_nll_is_a_contaminated_gaussian_and_charges_unused_observations():
    """loss.innovation_outlier_nll = C0: an update costs -log(exp(-nll) + exp(-C0)) (close to nll
    for an inlier, to C0 for a gross outlier: one huge innovation no longer decides the mean), an
    unused observation of a mapped landmark (rejected / ambiguous / dropped / deferred) costs C0, a
    first sighting and padding nothing; only the steps of obs_mask count; the gradient of a
    gross outlier's cost vanishes, an inlier's is ~1."""
    from dslam.filter.state import AMBIGUOUS, NEW, NONE, REJECTED

    c0 = 9.438
    dec = jnp.array([[UPDATE, NEW], [UPDATE, REJECTED], [AMBIGUOUS, NONE], [UPDATE, DEFERRED]], jnp.int32)
    nll = jnp.array([[-2.0, 0.0], [1000.0, 0.0], [0.0, 0.0], [3.0, 0.0]])
    mask = jnp.array([True, True, True, False])
    s, n = L.robust_innovation_nll(dec, nll, mask, c0)
    want = -np.logaddexp(2.0, -c0) - np.logaddexp(-1000.0, -c0) + 2 * c0  # 2 updates, rejected, ambiguous
    assert float(n) == 4 and float(s) == pytest.approx(want, rel=1e-12)
    assert -np.logaddexp(2.0, -c0) == pytest.approx(-2.0, abs=1e-4)  # an inlier: its Gaussian NLL
    assert -np.logaddexp(-1000.0, -c0) == pytest.approx(c0, abs=1e-12)  # a gross outlier: C0
    # numpy arrays give the same (the report scripts score runs with it)
    s_np, n_np = L.robust_innovation_nll(np.asarray(dec), np.asarray(nll), np.asarray(mask), c0)
    assert float(s_np) == pytest.approx(float(s), rel=1e-12) and float(n_np) == 4
    g = jax.grad(lambda x: L.robust_innovation_nll(dec, x, mask, c0)[0])(nll)
    assert float(g[0, 0]) == pytest.approx(1.0, abs=1e-4) and abs(float(g[1, 0])) < 1e-12
    assert float(g[3, 0]) == 0.0  # outside obs_mask
    # through loss_terms: None is the plain mean over updates, as before
    res = _result(
        jnp.zeros((4, 3)),
        jnp.broadcast_to(jnp.eye(3), (4, 3, 3)),
        jnp.zeros(3 + 2 * 2),
        jnp.array([True, False]),
        jnp.array([0, -1], jnp.int32),
        decision=dec,
        nll=nll,
    )
    truth = L.Truth(
        jnp.zeros((4, 3)),
        jnp.zeros(4, bool),
        jnp.zeros(4, bool),
        jnp.zeros((1, 2)),
        jnp.zeros(1, jnp.int32),
        jnp.zeros(1, bool),
        mask,
    )
    plain = L.loss_terms(res, truth, "known", ("innovation_nll",))["innovation_nll"]
    assert float(plain[0]) == pytest.approx(998.0) and float(plain[1]) == 2
    rob = L.loss_terms(res, truth, "known", ("innovation_nll",), outlier_nll=c0)["innovation_nll"]
    assert float(rob[0]) == pytest.approx(want, rel=1e-12) and float(rob[1]) == 4
    cfg = load_config(None, ["loss.innovation_outlier_nll=9.438", "loss.innovation_nll=1"])
    assert cfg.loss.innovation_outlier_nll == 9.438 and load_config(None).loss.innovation_outlier_nll is None

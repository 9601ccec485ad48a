"""The observation step (the low-rank update / initialisation) and its custom VJP
equal the dense textbook formulas (``ekf.slot_stats`` + ``core.update`` /
``core.initialise``) and their autodiff, for every decision and every
differentiable input and output."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dslam.filter import core, ekf
from dslam.filter.model import make_gates
from dslam.filter.observe import LOG_2PI, decide, make_observe
from dslam.filter.state import NEW, NONE, UPDATE, SlamState
from dslam.models.geometry import wrap_angle
from dslam.models.measurement import RangeBearing


N = 4
D = 3 + 2 * N
MEAS = RangeBearing(offset_x=0.3, offset_y=-0.1, bearing_offset=0.2)


def _state(seed, n_active=2):
    rng = np.random.default_rng(seed)
    active = np.arange(N) < n_active
    A = rng.normal(size=(D, D))
    P = A @ A.T / D + 0.1 * np.eye(D)
    mask = np.ones(D, bool)
    for s in np.flatnonzero(~active):  # inactive slots: zero rows/columns
        mask[3 + 2 * s : 5 + 2 * s] = False
    P = P * np.outer(mask, mask)
    mean = np.where(mask, rng.normal(size=D) * 3, 0.0)
    mean[:3] = [0.5, -0.3, 0.4]
    ids = np.where(active, np.arange(N), -1).astype(np.int32)
    return SlamState(jnp.asarray(mean), jnp.asarray(P), jnp.asarray(active), jnp.asarray(ids))


def _dense_iekf(st, j, z, R, nu, S, Hx, Hl, iterations):
    """The iterated EKF on the whole state with dense H: x_{i+1} = x0 + P H_i^T S_i^-1 a_i,
    a_i = z - h(x_i) - H_i (x0 - x_i). Returns the last (a, S, Hx, Hl)."""
    x0 = st.mean
    for _ in range(iterations - 1):
        H = core._dense_H(D, j, Hx, Hl, x0.dtype)
        xi = x0 + st.cov @ H.T @ jnp.linalg.solve(S, nu)
        nu_i, S, _, Hx, Hl = ekf.slot_stats(st._replace(mean=xi), MEAS, z, R, j)
        dx = (x0 - xi).at[2].set(wrap_angle(x0[2] - xi[2]))
        nu = nu_i - core._dense_H(D, j, Hx, Hl, x0.dtype) @ dx
    return nu, S, Hx, Hl


def _plain(fej, iterations=1):
    """Autodiff reference built from the plain functions (FEJ: Jacobians at ``fe``;
    ``iterations`` > 1: the dense iterated EKF)."""

    def plain(mean, P, fe, z, R, active, ids, mask, zid, gates):
        st = SlamState(mean, P, active, ids)
        stats = ekf.assoc_stats(jax.lax.stop_gradient(st), MEAS, jax.lax.stop_gradient(z), jax.lax.stop_gradient(R))
        decision, j, free = decide(st, stats, "known", gates, mask, zid)
        nu, S, d, Hx, Hl = ekf.slot_stats(st, MEAS, z, R, j, fe if fej else None)
        nu0, S0 = nu, S
        if iterations > 1:
            nu, S, Hx, Hl = _dense_iekf(st, j, z, R, nu, S, Hx, Hl, iterations)
        branch = jnp.where(decision == UPDATE, 1, jnp.where(decision == NEW, 2, 0))
        new = jax.lax.switch(
            branch,
            [
                lambda: st,
                lambda: core.update(st, j, nu, S, Hx, Hl, R),
                lambda: core.initialise(st, MEAS, free, z, R, jnp.where(zid >= 0, zid, free)),
            ],
        )
        if fej:  # a new landmark's first estimate is its initial mean
            i0f = core._index(free)
            fe = jnp.where(
                decision == NEW,
                jax.lax.dynamic_update_slice(fe, jax.lax.dynamic_slice(new.mean, (i0f,), (2,)), (i0f,)),
                fe,
            )
        seen = (decision != NONE) & jnp.any(active)
        nis = jnp.where(seen, d, 0.0)
        nll = jnp.where(decision == UPDATE, 0.5 * (nis + ekf.logdet2(S0)) + LOG_2PI, 0.0)
        return new.mean, new.cov, fe, jnp.where(seen, nu0, 0.0), nis, nll, decision

    return plain


def _custom(fej, iterations=1):
    def custom(*args):
        (mean, P, fe, _, _), (innov, nis, nll, decision, _, _) = make_observe(MEAS, "known", fej, iterations)(*args)
        return mean, P, fe, innov, nis, nll, decision

    return custom


def _first_estimates(st, seed):
    """First estimates near the mean (FEJ): pose and active landmarks moved by ~0.3."""
    rng = np.random.default_rng(100 + seed)
    act = np.concatenate([[True] * 3, np.repeat(np.asarray(st.active), 2)])
    return jnp.asarray(np.where(act, np.asarray(st.mean) + 0.3 * rng.normal(size=D), 0.0))


CASES = {  # name: (state seed, active slots, observation id, mask, expected decision)
    "update": (0, 2, 1, True, UPDATE),
    "new": (0, 2, 3, True, NEW),
    "first": (1, 0, 0, True, NEW),
    "padded": (0, 2, 1, False, NONE),
}


@pytest.mark.parametrize("variant", ["ekf", "fej", "iekf3"])
@pytest.mark.parametrize("case", list(CASES))
def test_observation_vjp_equals_autodiff(case, variant):
    fej, iterations = variant == "fej", 3 if variant == "iekf3" else 1
    seed, n_active, zid, mask, expected = CASES[case]
    st = _state(seed, n_active)
    fe = _first_estimates(st, seed) if fej else jnp.zeros((0,))
    z = jnp.asarray([4.0, 0.3])
    R = jnp.asarray([[0.04, 0.003], [0.003, 0.002]])
    gates = make_gates(5.99, 40.0, 1e6)
    rest = (st.active, st.ids, jnp.asarray(mask), jnp.int32(zid), gates)

    def f(fn):  # (differentiable outputs, decision)
        return lambda mean, P, fe, z, R: (lambda o: (o[:6], o[6]))(fn(mean, P, fe, z, R, *rest))

    args = (st.mean, st.cov, fe, z, R)
    rng = np.random.default_rng(1)
    cot = tuple(jnp.asarray(rng.normal(size=o.shape)) for o in jax.eval_shape(f(_custom(fej, iterations)), *args)[0])

    def outputs_and_vjp(fn):  # one compiled program per function (eager dispatch is slow)
        def run(a, c):
            out, vjp, decision = jax.vjp(fn, *a, has_aux=True)
            return out, vjp(c), decision

        return jax.jit(run)(args, cot)

    out_c, g_c, dec = outputs_and_vjp(f(_custom(fej, iterations)))
    out_p, g_p, _ = outputs_and_vjp(f(_plain(fej, iterations)))
    assert int(dec) == expected
    for a, b in zip(out_c, out_p):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12)
    if (fej or iterations > 1) and expected == UPDATE:  # the first estimates / iterations change the update
        out_e = jax.jit(f(_custom(False)))(st.mean, st.cov, jnp.zeros((0,)), z, R)[0]
        assert float(jnp.abs(out_e[1] - out_c[1]).max()) > 1e-4
    for name, gc, gp in zip(["mean", "P", "fe", "z", "R"], g_c, g_p):
        if name in ("P", "R"):  # symmetric inputs: only the symmetric part of the cotangent
            gc, gp = 0.5 * (gc + gc.T), 0.5 * (gp + gp.T)  # matters (P's tangents are always symmetric)
        np.testing.assert_allclose(gc, gp, rtol=1e-9, atol=1e-10, err_msg=f"{case}: d/d{name}")
    if expected == UPDATE:  # the update's VJP is far from the identity's
        assert float(jnp.abs(g_c[1] - cot[1]).max()) > 1e-3
    if fej and mask:  # a gradient reaches the first estimates
        assert float(jnp.abs(g_c[2] - cot[2]).max()) > 1e-6


@pytest.mark.parametrize("fej", [False, True], ids=["ekf", "fej"])
def test_observation_vmap_of_grad_matches_loop(fej):
    """Batched over different decisions (the switch becomes a select under vmap)."""
    st = _state(0, 2)
    fe = _first_estimates(st, 0) if fej else jnp.zeros((0,))
    z = jnp.asarray([4.0, 0.3])
    R = jnp.asarray([[0.04, 0.003], [0.003, 0.002]])
    gates = make_gates(5.99, 40.0, 1e6)
    obs = make_observe(MEAS, "known", fej)

    def loss(mean, P, fe, zid, mask):
        (m, P2, fe2, _, _), (innov, nis, nll, _, _, _) = obs(mean, P, fe, z, R, st.active, st.ids, mask, zid, gates)
        return jnp.sum(m**2) + jnp.sum(jnp.sin(P2)) + jnp.sum(jnp.cos(fe2)) + jnp.sum(innov) + nis + nll

    zids = jnp.asarray([1, 3, 0], jnp.int32)
    masks = jnp.asarray([True, True, False])
    grad = jax.grad(loss, argnums=(0, 1, 2))
    gv = jax.jit(jax.vmap(grad, in_axes=(None, None, None, 0, 0)))(st.mean, st.cov, fe, zids, masks)
    grad = jax.jit(grad)
    for b in range(3):
        gs = grad(st.mean, st.cov, fe, zids[b], masks[b])
        for x, y in zip(gv, gs):
            np.testing.assert_allclose(x[b], y, rtol=1e-12, atol=1e-12)


def test_inverse_jacobians_match_autodiff():
    pose = jnp.asarray([1.0, -2.0, 0.7])
    z = jnp.asarray([5.0, -0.4])
    lm, Gx, Gz = MEAS.inverse_and_jacobians(pose, z)
    aGx, aGz = jax.jacfwd(MEAS.inverse, argnums=(0, 1))(pose, z)
    np.testing.assert_allclose(lm, MEAS.inverse(pose, z), rtol=1e-14)
    np.testing.assert_allclose(Gx, aGx, rtol=1e-12, atol=1e-14)
    np.testing.assert_allclose(Gz, aGz, rtol=1e-12, atol=1e-14)


@pytest.mark.slow  # fast tier, cold compilation cache: 10-25 s
def test_iterated_update_reaches_the_map_estimate():
    """The iterated EKF is Gauss-Newton on the update's MAP problem, min (x - x0)^T P^-1
    (x - x0) + (z - h(x))^T R^-1 (z - h(x)): after enough iterations its mean is a
    stationary point (P^-1 (x - x0) = H(x)^T R^-1 (z - h(x))); one EKF step, with this
    large an innovation, is not."""
    st = _state(0, 2)
    z = jnp.asarray([3.0, 0.9])  # far from the prediction: a nonlinear update
    R = jnp.asarray([[0.04, 0.0], [0.0, 0.002]])
    gates = make_gates(1e6, 2e6, None)  # accept it as an update of landmark 1
    rest = (st.active, st.ids, jnp.asarray(True), jnp.int32(1), gates)

    def stationarity(iterations):
        mean = jax.jit(_custom(False, iterations))(st.mean, st.cov, jnp.zeros((0,)), z, R, *rest)[0]
        nu, _, _, Hx, Hl = ekf.slot_stats(st._replace(mean=mean), MEAS, z, R, jnp.int32(1))
        H = core._dense_H(D, jnp.int32(1), Hx, Hl, mean.dtype)[:, :a]
        Pa, dx = st.cov[:a, :a], (mean - st.mean)[:a]  # the pose and the active slots (P is
        g = jnp.linalg.solve(Pa, dx) - H.T @ jnp.linalg.solve(R, nu)  # singular on empty ones)
        assert float(jnp.abs((mean - st.mean)[a:]).max()) == 0.0
        return float(jnp.linalg.norm(g)), float(jnp.linalg.norm(jnp.linalg.solve(Pa, dx)))

    a = 3 + 2 * 2

    g1, scale = stationarity(1)
    g30, _ = stationarity(30)
    assert g1 > 1e-2 * scale, (g1, scale)
    assert g30 < 1e-8 * scale, (g30, scale)

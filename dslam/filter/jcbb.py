"""Joint compatibility branch and bound (Neira & Tardós, 2001) for one frame.

``assoc.mode: jcbb``: before a frame's observations are processed one after another,
:func:`frame_pairing` chooses, for all M observations together, the hypothesis (each
observation paired with one active landmark, or left unpaired; no landmark paired
twice) that is *jointly* compatible with the most pairings, ties broken by the lowest
joint NIS. A hypothesis with k pairings is jointly compatible if its joint NIS
``nu^T S^-1 nu`` (nu (2k,) the stacked innovations, S (2k, 2k) = H P H^T + blockdiag(R),
cross-covariances through the shared state) is below the chi-square quantile with 2k
degrees of freedom at the confidence of the individual gate ``assoc.gate`` (2 dof:
``1 - exp(-gate / 2)``, so k = 1 is the individual gate itself).

The search (all inside ``jit``, fixed shapes):

* candidates: per observation the ``K`` (``assoc.jcbb_candidates``) individually
  compatible active landmarks (NIS < gate) of lowest NIS, as (M, K) slots;
* the (2C, 2C) covariance ``G`` of the innovations of all C = M K candidate pairings,
  from the state covariance restricted to the pose and the candidates' slots;
* depth-first branch and bound over the observations in order (at each depth the
  candidates by increasing NIS, then "unpaired", straight to it past the last valid
  candidate), in a ``lax.while_loop`` whose state is
  one (2M, 2M) Cholesky factor of the current partial hypothesis, built one 2-row block per
  depth (unpaired observations hold identity rows), its whitened innovation (2M,) and the
  prefix NIS and pairing counts (M+1,): adding a pairing costs one masked triangular solve
  and a 2x2 Cholesky. A branch is cut when its pairings plus the observations left that
  have candidates cannot beat the best (or only tie it at no lower NIS);
* at most ``assoc.jcbb_max_nodes`` loop iterations (each visit of a node, a descent or a
  backtrack counts one); a search cut short returns the best hypothesis found so far (the
  first one reached is complete after at most M (K + 1) iterations).

The decision is discrete: every input is ``stop_gradient``-ed; the updates the pairing
selects are applied (and differentiated) by the existing per-observation step
(:mod:`dslam.filter.observe`). :func:`dslam.reference.numpy_ekf.jcbb_np` is the same
search in NumPy (dense matrices), visiting the same nodes in the same order.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from jax import lax
from jax.scipy.linalg import solve_triangular

from dslam.filter import ekf
from dslam.filter.state import SlamState


def joint_confidence(gate):
    """The confidence of the 2-dof chi-square gate ``gate``: ``1 - exp(-gate / 2)``."""
    return 1.0 - jnp.exp(-0.5 * gate)


def chi2_even_quantiles(gate, kmax: int, iterations: int = 80):
    """(kmax + 1,) chi-square quantiles with 2k degrees of freedom (k = 0 .. kmax) at the
    confidence of the 2-dof gate ``gate`` (k = 0: 0; k = 1: ``gate``).

    For even degrees of freedom the upper tail is ``exp(-x/2) sum_{i<k} (x/2)^i / i!``; the
    quantile is found by bisection on ``log`` of that tail (``iterations`` halvings of
    [0, hi], hi = an upper bound), in the dtype of ``gate``. Equals
    ``scipy.stats.chi2.ppf(1 - exp(-gate/2), 2k)`` to rounding (tested).
    """
    gate = jnp.asarray(gate)
    k = jnp.arange(kmax + 1, dtype=gate.dtype)
    log_tail_target = -0.5 * gate  # log(1 - confidence)

    def log_tail(x):  # (kmax+1,) log P(X > x), X ~ chi2(2k)
        h = 0.5 * x
        i = jnp.arange(kmax, dtype=gate.dtype)  # terms i = 0 .. kmax-1
        log_terms = i[None, :] * jnp.log(jnp.maximum(h, 1e-30))[:, None] - jax.scipy.special.gammaln(i + 1.0)[None, :]
        log_terms = jnp.where(i[None, :] < k[:, None], log_terms, -jnp.inf)
        return -h + jax.scipy.special.logsumexp(log_terms, axis=1)

    lo = jnp.zeros_like(k)
    hi = 2.0 * (gate + 2.0 * k) + 20.0 * jnp.sqrt(k + 1.0)  # the quantile lies below (tail < target there)
    hi = jnp.maximum(hi, 2.0 * gate + 10.0)

    def body(_, c):
        lo, hi = c
        mid = 0.5 * (lo + hi)
        above = log_tail(mid) > log_tail_target  # tail still too heavy: quantile is higher
        return jnp.where(above, mid, lo), jnp.where(above, hi, mid)

    lo, hi = lax.fori_loop(0, iterations, body, (lo, hi))
    q = 0.5 * (lo + hi)
    return jnp.where(k == 0, 0.0, q).astype(gate.dtype)


def candidates(mean, P, active, z, R, zmask, meas, gate, K: int):
    """Individually compatible candidates of every observation.

    mean (D,), P (D, D), active (N,), z (M, 2), R (M, 2, 2), zmask (M,). Returns
    slots (M, K) int32 (the K active landmarks of lowest NIS, increasing), valid (M, K)
    bool (NIS < gate and the observation real), nu (M, K, 2), Hx (M, K, 2, 3), Hl (M, K, 2, 2).
    """
    N = active.shape[0]
    st = SlamState(mean, P, active, jnp.zeros(N, jnp.int32))

    def one(zi, Ri, mi):
        d = ekf.assoc_stats(st, meas, zi, Ri).d
        dm = jnp.where(active & mi, d, ekf.BIG)
        neg, idx = lax.top_k(-dm, K)
        return idx.astype(jnp.int32), (-neg < gate) & mi

    slots, valid = jax.vmap(one)(z, R, zmask)
    pose = mean[:3]
    lms = mean[3:].reshape(N, 2)[slots]  # (M, K, 2)
    lms = jnp.where(active[slots][..., None], lms, meas.safe_landmark(pose))

    def inn(zi, lmi):
        return meas.innovations_and_jacobians(pose, lmi, zi)

    nu, Hx, Hl = jax.vmap(inn)(z, lms)
    return slots, valid, nu, Hx, Hl


def pair_covariance(P, slots, Hx, Hl, R):
    """(2C, 2C) covariance of the innovations of the C = M K candidate pairings.

    Block (a, b) = H_a P H_b^T (+ R_i where a = b), H_a = [Hx_a at the pose, Hl_a at
    the slot of a]; computed on the (3 + 2C) rows of P the candidates touch.
    """
    M, K = slots.shape
    C = M * K
    idx = jnp.concatenate(
        [
            jnp.arange(3, dtype=jnp.int32),
            (3 + 2 * slots.reshape(C)[:, None] + jnp.arange(2, dtype=jnp.int32)).reshape(2 * C),
        ]
    )
    Pr = P[idx][:, idx]  # (3 + 2C, 3 + 2C)
    Hxr = Hx.reshape(C, 2, 3)
    Hlr = Hl.reshape(C, 2, 2)
    H = jnp.zeros((C, 2, 3 + 2 * C), P.dtype)
    H = H.at[:, :, :3].set(Hxr)
    blk = jnp.zeros((C, 2, C, 2), P.dtype).at[jnp.arange(C), :, jnp.arange(C), :].set(Hlr)
    H = H.at[:, :, 3:].set(blk.reshape(C, 2, 2 * C)).reshape(2 * C, 3 + 2 * C)
    G = H @ Pr @ H.T
    Rr = jnp.broadcast_to(R[:, None], (M, K, 2, 2)).reshape(C, 2, 2)
    Rb = jnp.zeros((C, 2, C, 2), P.dtype).at[jnp.arange(C), :, jnp.arange(C), :].set(Rr).reshape(2 * C, 2 * C)
    G = G + Rb
    return 0.5 * (G + G.T)


def search(slots, valid, nu, G, chi2, max_nodes: int):
    """Depth-first branch and bound (see the module docstring).

    slots, valid (M, K); nu (M, K, 2); G (2MK, 2MK); chi2 (M + 1,) thresholds by pairing
    count. Returns (choice (M,) int32 in 0..K, K = unpaired; pairings (); joint NIS ();
    nodes () int32 iterations used).
    """
    M, K = slots.shape
    dtype = G.dtype
    has = jnp.any(valid, axis=1)
    # rem[i]: observations after i that have a candidate
    rem = jnp.concatenate([jnp.cumsum(has[::-1])[::-1][1:], jnp.zeros(1, jnp.int32)]).astype(jnp.int32)
    eye2 = jnp.eye(2, dtype=dtype)
    Gb = G.reshape(M * K, 2, M * K, 2)
    rowsM = jnp.arange(2 * M)

    def can_beat(npair, nis, r, best_np, best_nis):
        tot = npair + r
        return (tot > best_np) | ((tot == best_np) & (nis < best_nis))

    def cond(c):
        return (c["i"] >= 0) & (c["nodes"] < max_nodes)

    def body(c):
        i, opt, choice = c["i"], c["opt"], c["choice"]
        ii = jnp.minimum(i, M - 1)
        o = opt[ii]
        leaf = i >= M
        exhausted = (~leaf) & (o > K)
        npair_i, nis_i = c["npair"][ii], c["nis"][ii]
        r = rem[ii]

        # try candidate o of observation ii (o < K)
        oc = jnp.minimum(o, K - 1)
        ci = ii * K + oc
        slot_c = slots[ii, oc]
        before = jnp.arange(M) < ii
        paired_before = before & (choice < K)
        used = jnp.any(paired_before & (slots[jnp.arange(M), jnp.minimum(choice, K - 1)] == slot_c))
        cprev = jnp.arange(M) * K + jnp.minimum(choice, K - 1)  # (M,)
        s = Gb[ci][:, cprev, :]  # (2, M, 2)
        s = jnp.where(paired_before[None, :, None], s, 0.0).reshape(2, 2 * M)
        live = rowsM < 2 * ii
        Lm = jnp.where(live[:, None] & live[None, :], c["L"], jnp.eye(2 * M, dtype=dtype))
        w = solve_triangular(Lm, s.T, lower=True)  # (2M, 2)
        w = jnp.where(live[:, None], w, 0.0)
        ym = jnp.where(live, c["y"], 0.0)
        Sc = Gb[ci, :, ci, :] - w.T @ w
        a = Sc[0, 0]
        l00 = jnp.sqrt(jnp.maximum(a, 0.0))
        l10 = Sc[1, 0] / jnp.where(l00 > 0, l00, 1.0)
        b = Sc[1, 1] - l10**2
        l11 = jnp.sqrt(jnp.maximum(b, 0.0))
        pd = (a > 0) & (b > 0)
        rvec = nu[ii, oc] - w.T @ ym
        y0 = rvec[0] / jnp.where(pd, l00, 1.0)
        y1 = (rvec[1] - l10 * y0) / jnp.where(pd, l11, 1.0)
        nis_new = nis_i + y0**2 + y1**2
        ok_c = (
            (o < K)
            & valid[ii, oc]
            & (~used)
            & pd
            & (nis_new < chi2[jnp.minimum(npair_i + 1, M)])
            & can_beat(npair_i + 1, nis_new, r, c["best_np"], c["best_nis"])
        )
        # unpaired (o == K)
        ok_u = (o == K) & can_beat(npair_i, nis_i, r, c["best_np"], c["best_nis"])
        descend = (~leaf) & (~exhausted) & (ok_c | ok_u)

        lblk = jnp.stack([jnp.stack([l00, jnp.zeros((), dtype)]), jnp.stack([l10, l11])])
        lrow_c = lax.dynamic_update_slice(w.T, lblk, (jnp.int32(0), 2 * ii))
        lrow_u = lax.dynamic_update_slice(jnp.zeros((2, 2 * M), dtype), eye2, (jnp.int32(0), 2 * ii))
        lrow = jnp.where(ok_c, lrow_c, lrow_u)
        yrow = jnp.where(ok_c, jnp.stack([y0, y1]), jnp.zeros(2, dtype))
        L2 = lax.dynamic_update_slice(c["L"], lrow, (2 * ii, jnp.int32(0)))
        y2 = lax.dynamic_update_slice(c["y"], yrow, (2 * ii,))
        np_next = jnp.where(ok_c, npair_i + 1, npair_i)
        nis_next = jnp.where(ok_c, nis_new, nis_i)

        # leaf: record if better
        np_leaf, nis_leaf = c["npair"][M], c["nis"][M]
        better = leaf & ((np_leaf > c["best_np"]) | ((np_leaf == c["best_np"]) & (nis_leaf < c["best_nis"])))

        new = dict(c)
        new["nodes"] = c["nodes"] + 1
        new["best_np"] = jnp.where(better, np_leaf, c["best_np"])
        new["best_nis"] = jnp.where(better, nis_leaf, c["best_nis"])
        new["best_choice"] = jnp.where(better, choice, c["best_choice"])
        # descend
        choice_d = choice.at[ii].set(jnp.where(ok_c, o, K))
        npair_d = c["npair"].at[ii + 1].set(np_next)
        nis_d = c["nis"].at[ii + 1].set(nis_next)
        # moves: leaf / exhausted -> back up one level and advance its option;
        # descend -> next depth, option 0; otherwise -> next option here
        back = leaf | exhausted
        i_back = i - 1
        ib = jnp.clip(i_back, 0, M - 1)
        opt_back = jnp.where(i_back >= 0, opt.at[ib].add(1), opt)
        opt_desc = opt.at[jnp.minimum(ii + 1, M - 1)].set(jnp.where(ii + 1 < M, 0, opt[M - 1]))
        # the valid candidates are a prefix: past the last one, go straight to "unpaired"
        opt_next = opt.at[ii].set(jnp.where((o < K) & ~valid[ii, oc], K, o + 1))
        new["i"] = jnp.where(back, i_back, jnp.where(descend, ii + 1, i))
        new["opt"] = jnp.where(back, opt_back, jnp.where(descend, opt_desc, opt_next))
        new["choice"] = jnp.where(descend, choice_d, choice)
        new["L"] = jnp.where(descend, L2, c["L"])
        new["y"] = jnp.where(descend, y2, c["y"])
        new["npair"] = jnp.where(descend, npair_d, c["npair"])
        new["nis"] = jnp.where(descend, nis_d, c["nis"])
        return new

    c0 = {
        "i": jnp.int32(0),
        "opt": jnp.zeros(M, jnp.int32),
        "choice": jnp.full(M, K, jnp.int32),
        "L": jnp.eye(2 * M, dtype=dtype),
        "y": jnp.zeros(2 * M, dtype),
        "npair": jnp.zeros(M + 1, jnp.int32),
        "nis": jnp.zeros(M + 1, dtype),
        "best_choice": jnp.full(M, K, jnp.int32),
        "best_np": jnp.int32(0),
        "best_nis": jnp.zeros((), dtype),
        "nodes": jnp.int32(0),
    }
    c = lax.while_loop(cond, body, c0)
    return c["best_choice"], c["best_np"], c["best_nis"], c["nodes"]


def frame_pairing(mean, P, active, z, R, zmask, meas, gate, K: int, max_nodes: int):
    """JCBB over one frame: (pair (M,) int32 slot paired with each observation, -1 = unpaired;
    nodes () int32). Inputs as in :func:`candidates`; no gradient flows through the choice."""
    mean, P, z, R, gate = lax.stop_gradient((mean, P, z, R, gate))
    M = z.shape[0]
    K = min(K, active.shape[0])
    slots, valid, nu, Hx, Hl = candidates(mean, P, active, z, R, zmask, meas, gate, K)
    G = pair_covariance(P, slots, Hx, Hl, R)
    chi2 = chi2_even_quantiles(gate, M)
    choice, _, _, nodes = search(slots, valid, nu, G, chi2, max_nodes)
    paired = choice < K
    pair = jnp.where(paired, slots[jnp.arange(M), jnp.minimum(choice, K - 1)], -1).astype(jnp.int32)
    return pair, nodes

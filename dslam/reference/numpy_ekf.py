"""Plain-loop float64 NumPy EKF-SLAM: the reference the JAX filter must match.

Written for clarity, not speed: dense (D, D) Jacobians, the literal Joseph
form, a Python loop over landmarks for association. Same models, same
decisions, same outputs as :func:`dslam.filter.scan.run_filter`.

``fej=True`` is the first-estimates Jacobian EKF (Huang, Mourikis & Roumeliotis):
the measurement Jacobians of an update are evaluated at the step's propagated pose
and at the landmark's first (initial) estimate, the innovation at the current
mean; the motion Jacobian's heading column is the 90 deg rotation of the
displacement between successive *propagated* positions. Association uses the
Jacobians at the current mean, as the JAX filter does.

``iterations=n > 1`` is the iterated EKF update (Bell & Cathey), written on the whole
state: x_{i+1} = x0 + K_i (z - h(x_i) - H_i (x0 - x_i)), K_i and H_i at x_i, the
covariance from the last K, H; the NIS and NLL stay those of the first linearisation.

``iterate_when=f`` (with ``iterations`` > 1) iterates only the updates for which the same
criterion as ``defer_new`` holds (with factor f), starting from the current estimate's
Jacobians also in the FEJ filter; the other updates keep one (FEJ or standard) linearisation.

``defer_new=f`` defers a new landmark (decision DEFERRED, the observation discarded) while
``2 r var > f sigma_r``, ``var`` the heading variance given the mapped landmarks (a dense
solve here), with two or more landmarks mapped.

``recover=settings`` (a :class:`dslam.filter.recover.RecoverySettings`, known association)
is the divergence recovery of :mod:`dslam.filter.recover`: after each step, a frame whose
sightings of mapped landmarks were (at least ``min_rejected``, and ``reject_frac`` of them)
rejected by the outlier gate counts as bad, a frame with a sighting otherwise as good;
``frames`` bad frames in a row whose rejected sightings hold two or more distinct landmarks
move the pose by the 2-D Procrustes fit of those sightings and reset its covariance to ``diag(pose_std^2)``
with no cross terms, pairs summed one by one.

``assoc_mode="jcbb"``: joint compatibility branch and bound over each frame (:func:`jcbb_np`,
the search of :mod:`dslam.filter.jcbb` written with dense matrices and a dense solve of the
joint NIS per node); a paired observation updates its landmark, an unpaired one is new
outside the new-landmark gate of every landmark, else discarded (AMBIGUOUS).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from dslam.reference.models_np import wrap

NONE, UPDATE, NEW, AMBIGUOUS, DROPPED, REJECTED, DEFERRED = 0, 1, 2, 3, 4, 5, 6

LOG_2PI = math.log(2.0 * math.pi)


@dataclass
class NumpyNoise:
    """Covariances in natural (radian) units.

    control_cov (U,U); pose_cov_rate (3,3) per second; meas_cov (2,2); init_cov (3,3);
    control_scale (U,) and meas_scale (2,) multiply stream-supplied covariances.
    """

    control_cov: np.ndarray
    pose_cov_rate: np.ndarray
    meas_cov: np.ndarray
    init_cov: np.ndarray
    control_scale: np.ndarray
    meas_scale: np.ndarray

    @classmethod
    def from_params(cls, params) -> "NumpyNoise":
        """From a :class:`dslam.models.noise.NoiseParams`."""
        e2 = lambda a: np.exp(2.0 * np.asarray(a, dtype=np.float64))  # noqa: E731
        return cls(
            np.diag(e2(params.log_control_std)),
            np.diag(e2(params.log_pose_std)),
            np.diag(e2(params.log_meas_std)),
            np.diag(e2(params.log_init_std)),
            np.exp(np.asarray(params.log_control_scale, np.float64)),
            np.exp(np.asarray(params.log_meas_scale, np.float64)),
        )


def _dense_H_S(Hx, Hl, j, P, R):
    """The dense (2, D) Jacobian of an observation of slot ``j`` and its S = H P H^T + R."""
    H = np.zeros((2, P.shape[0]))
    H[:, :3] = Hx
    H[:, 3 + 2 * j : 5 + 2 * j] = Hl
    S = H @ P @ H.T + R
    return H, 0.5 * (S + S.T)


def _poorly_linearised(P, active, z, R, factor) -> bool:
    """``2 r var > factor sigma_r`` with two or more landmarks mapped, ``var`` the heading
    variance given the mapped landmarks (a dense solve)."""
    if int(active.sum()) < 2:
        return False
    idx = [3 + 2 * jj + c for jj in range(active.shape[0]) if active[jj] for c in (0, 1)]
    b = P[idx, 2]
    var = P[2, 2] - b @ np.linalg.solve(P[np.ix_(idx, idx)], b)
    return bool(2.0 * z[0] * var > factor * math.sqrt(R[0, 0]))


def _relocalise(x, P, pairs, pose_std):
    """The recovery on the dense state: ``pairs`` a list of (q (2,), m (2,), slot); returns (x, P)."""
    x, P = x.copy(), P.copy()
    q = np.array([a for a, _, _ in pairs])
    m = np.array([b for _, b, _ in pairs])
    mq, mm = q.mean(0), m.mean(0)
    C = sum(np.outer(a - mq, b - mm) for a, b in zip(q, m)) / len(pairs)
    theta = math.atan2(C[0, 1] - C[1, 0], C[0, 0] + C[1, 1])
    Rot = np.array([[math.cos(theta), -math.sin(theta)], [math.sin(theta), math.cos(theta)]])
    t = mm - Rot @ mq
    x[:2] = Rot @ x[:2] + t
    x[2] = wrap(x[2] + theta)
    P[:3, :] = 0.0
    P[:, :3] = 0.0
    P[:3, :3] = np.diag(np.asarray(pose_std, np.float64) ** 2)
    return x, P


def chi2_even_quantiles_np(gate, kmax: int) -> np.ndarray:
    """(kmax + 1,) chi-square quantiles with 2k dof at the confidence of the 2-dof gate (k = 0: 0)."""
    from scipy.stats import chi2

    conf = 1.0 - math.exp(-0.5 * gate)
    return np.array([0.0] + [float(chi2.ppf(conf, 2 * k)) for k in range(1, kmax + 1)])


def jcbb_np(x, P, active, zs, Rs, mask, meas, gate, K: int, max_nodes: int):
    """JCBB over one frame (see :mod:`dslam.filter.jcbb`): the same candidates, the same
    depth-first order and the same iteration count, each joint NIS by a dense solve.

    x (D,), P (D, D), active (N,), zs (M, 2), Rs (M, 2, 2), mask (M,). Returns
    (pair (M,) slot or -1, nodes used).
    """
    M, N = zs.shape[0], active.shape[0]
    K = min(K, N)
    cand = [[] for _ in range(M)]  # per observation: (slot, nu (2,), H (2, D)) by increasing NIS
    for i in range(M):
        if not mask[i]:
            continue
        ds = []
        for j in range(N):
            if not active[j]:
                continue
            zhat, Hx, Hl = meas.predict(x[:3], x[3 + 2 * j : 5 + 2 * j])
            H, S = _dense_H_S(Hx, Hl, j, P, Rs[i])
            nu = zs[i] - zhat
            nu[1] = wrap(nu[1])
            ds.append((float(nu @ np.linalg.solve(S, nu)), j, nu, H))
        ds.sort(key=lambda t: (t[0], t[1]))
        cand[i] = [(j, nu, H) for d, j, nu, H in ds[:K] if d < gate]
    chi2 = chi2_even_quantiles_np(gate, M)
    has = [len(c) > 0 for c in cand]
    rem = [sum(has[i + 1 :]) for i in range(M)]

    def joint_nis(pairs):
        """pairs: [(obs, slot, nu, H)] -> joint NIS, or None if S is not positive definite."""
        nu = np.concatenate([p[2] for p in pairs])
        H = np.concatenate([p[3] for p in pairs])
        R = np.zeros((2 * len(pairs), 2 * len(pairs)))
        for a, p in enumerate(pairs):
            R[2 * a : 2 * a + 2, 2 * a : 2 * a + 2] = Rs[p[0]]
        S = H @ P @ H.T + R
        S = 0.5 * (S + S.T)
        try:
            Lc = np.linalg.cholesky(S)
        except np.linalg.LinAlgError:
            return None
        y = np.linalg.solve(Lc, nu)
        return float(y @ y)

    def can_beat(npair, nis, r):
        tot = npair + r
        return tot > best[0] or (tot == best[0] and nis < best[1])

    best = [0, 0.0, [-1] * M]  # pairings, joint NIS, pair
    i, nodes = 0, 0
    opt = [0] * M
    chosen = [None] * M  # per depth: (obs, slot, nu, H) or None
    npair, nis = [0] * (M + 1), [0.0] * (M + 1)
    while i >= 0 and nodes < max_nodes:
        nodes += 1
        if i >= M:  # a leaf: complete hypothesis
            if npair[M] > best[0] or (npair[M] == best[0] and nis[M] < best[1]):
                best = [npair[M], nis[M], [c[1] if c is not None else -1 for c in chosen]]
            i -= 1
            opt[i] += 1
            continue
        o = opt[i]
        if o > K:  # every option of this observation tried
            i -= 1
            if i >= 0:
                opt[i] += 1
            continue
        if o < K:
            ok = False
            if o < len(cand[i]):
                slot, nu, H = cand[i][o]
                used = any(c is not None and c[1] == slot for c in chosen[:i])
                if not used:
                    pairs = [c for c in chosen[:i] if c is not None] + [(i, slot, nu, H)]
                    v = joint_nis(pairs)
                    ok = v is not None and v < chi2[npair[i] + 1] and can_beat(npair[i] + 1, v, rem[i])
            if ok:
                chosen[i] = (i, slot, nu, H)
                npair[i + 1], nis[i + 1] = npair[i] + 1, v
            else:  # past the last candidate: straight to "unpaired"
                opt[i] = K if o >= len(cand[i]) else opt[i] + 1
                continue
        else:  # unpaired
            if not can_beat(npair[i], nis[i], rem[i]):
                opt[i] += 1
                continue
            chosen[i] = None
            npair[i + 1], nis[i + 1] = npair[i], nis[i]
        i += 1
        if i < M:
            opt[i] = 0
    return np.asarray(best[2], dtype=np.int64), nodes


def numpy_ekf_slam(
    steps,
    pose0,
    noise: NumpyNoise,
    motion,
    meas,
    capacity: int,
    assoc_mode="nn",
    gate=5.99,
    new_gate=40.0,
    outlier_gate=None,
    store_cov=False,
    fej=False,
    iterations=1,
    defer_new=None,
    iterate_when=None,
    jcbb_candidates=4,
    jcbb_max_nodes=2000,
    recover=None,
    gate_inflation=None,
) -> dict:
    """Run the reference filter.

    Args:
        steps: a :class:`dslam.data.stream.Steps` of NumPy arrays (T steps, M obs).
        pose0: (3,) initial pose.
        motion, meas: NumPy models from :mod:`dslam.reference.models_np`.
        fej, iterations, defer_new, iterate_when: the filter variants of the module docstring
            (``filter.fej``, ``filter.iterations``, ``assoc.defer_new``, ``filter.iterate_when``);
            jcbb_candidates, jcbb_max_nodes: ``assoc.*`` of ``assoc_mode="jcbb"``.
        gate_inflation: (range variance, bearing variance) added to R in the association
            tests only (nn / jcbb: the gates and JCBB), not the update; None = off.
        recover: ``recover.*`` (module docstring): an object with ``frames``, ``min_rejected``,
            ``reject_frac`` and ``pose_std`` [m, m, rad], or None.
    Returns:
        dict with ``pose`` (T,3), ``pose_cov`` (T,3,3), ``innov`` (T,M,2), ``nis`` (T,M),
        ``innov_nll`` (T,M), ``decision`` (T,M), ``slot`` (T,M), ``iterated`` (T,M) (bool: an
        iterated update), ``mean`` (D,), ``cov`` (D,D),
        ``active`` (N,), ``ids`` (N,), ``recovered`` (T,) (bool: the recovery ran after that step;
        all False without ``recover``), ``covs`` (T,D,D) if ``store_cov``, and with ``jcbb``
        ``jcbb_nodes`` (T,) search iterations per frame (0 without observations).
    """
    T, M = steps.z_mask.shape
    N = capacity
    D = 3 + 2 * N
    x = np.zeros(D)
    x[:3] = pose0
    P = np.zeros((D, D))
    P[:3, :3] = noise.init_cov
    active = np.zeros(N, dtype=bool)
    ids = -np.ones(N, dtype=np.int64)
    out = {
        k: []
        for k in (
            "pose",
            "pose_cov",
            "innov",
            "nis",
            "innov_nll",
            "decision",
            "slot",
            "iterated",
            "recovered",
            "covs",
            "jcbb_nodes",
        )
    }
    fe = x.copy()  # FEJ: [propagated pose, first landmark estimates]
    bad_run, pairs = 0, []  # recovery: bad frames in a row, their rejected (q, m, slot)

    for k in range(T):
        dt = float(steps.dt[k])
        u = np.asarray(steps.u[k], dtype=np.float64)
        # ---- predict
        new_pose, F, G = motion.step(x[:3], u, dt)
        if fej:  # d(new position)/d(heading) = J (new - propagated old), J = rot(90 deg)
            d = new_pose[:2] - fe[:2]
            F = F.copy()
            F[0, 2], F[1, 2] = -d[1], d[0]
        if steps.u_cov is not None:
            s = noise.control_scale
            Su = np.outer(s, s) * steps.u_cov[k]
        else:
            Su = noise.control_cov
        Ff = np.eye(D)
        Ff[:3, :3] = F
        Qf = np.zeros((D, D))
        Qf[:3, :3] = G @ Su @ G.T + noise.pose_cov_rate * dt
        P = Ff @ P @ Ff.T + Qf
        P = 0.5 * (P + P.T)
        x[:3] = new_pose
        fe[:3] = new_pose
        # ---- observations, one after another
        row = {
            "innov": np.zeros((M, 2)),
            "nis": np.zeros(M),
            "innov_nll": np.zeros(M),
            "decision": np.zeros(M, dtype=np.int64),
            "slot": -np.ones(M, dtype=np.int64),
            "iterated": np.zeros(M, dtype=bool),
        }
        n_seen = n_rej = 0

        def meas_cov(m):
            if steps.z_cov is not None:
                s = noise.meas_scale
                return np.outer(s, s) * steps.z_cov[k, m]
            return noise.meas_cov

        pair = -np.ones(M, dtype=np.int64)
        # the association tests' extra covariance (never with the known association)
        Fg = np.diag(gate_inflation) if (gate_inflation is not None and assoc_mode != "known") else np.zeros((2, 2))
        if assoc_mode == "jcbb":
            nodes = 0
            if np.any(steps.z_mask[k]):
                pair, nodes = jcbb_np(
                    x,
                    P,
                    active,
                    np.asarray(steps.z[k], np.float64),
                    np.stack([meas_cov(m) + Fg for m in range(M)]),
                    steps.z_mask[k],
                    meas,
                    gate,
                    jcbb_candidates,
                    jcbb_max_nodes,
                )
            out["jcbb_nodes"].append(nodes)
        for m in range(M):
            if not steps.z_mask[k, m]:
                continue
            z = np.asarray(steps.z[k, m], dtype=np.float64)
            zid = int(steps.z_id[k, m])
            if steps.z_cov is not None:
                s = noise.meas_scale
                R = np.outer(s, s) * steps.z_cov[k, m]
            else:
                R = noise.meas_cov
            # innovation statistics against each active landmark
            best, best_d, stats = -1, math.inf, {}
            for j in range(N):
                if not active[j]:
                    continue
                lm = x[3 + 2 * j : 5 + 2 * j]
                zhat, Hx, Hl = meas.predict(x[:3], lm)
                H, S = _dense_H_S(Hx, Hl, j, P, R)
                nu = z - zhat
                nu[1] = wrap(nu[1])
                d = float(nu @ np.linalg.solve(S, nu))
                stats[j] = (nu, S, H, d)
                dg = d if not Fg.any() else float(nu @ np.linalg.solve(S + Fg, nu))  # the gating distance
                if dg < best_d:
                    best, best_d = j, dg
            n_active = int(active.sum())
            free = int(np.argmin(active)) if n_active < N else -1
            new_or_drop = DROPPED if n_active >= N else NEW
            if n_active > 0 and best_d < gate:
                decision = UPDATE
            elif n_active == 0 or best_d > new_gate:
                decision = new_or_drop
            else:
                decision = AMBIGUOUS
            j = best
            if assoc_mode == "jcbb":
                if pair[m] >= 0:
                    j, decision = int(pair[m]), UPDATE
                elif decision == UPDATE:  # inside the gate of a landmark JCBB did not pair
                    decision = AMBIGUOUS
            if assoc_mode == "known" and zid >= 0:
                match = [jj for jj in range(N) if active[jj] and ids[jj] == zid]
                if match:
                    j = match[0]
                    decision = UPDATE
                    if outlier_gate is not None and stats[j][3] > outlier_gate:
                        decision = REJECTED
                else:
                    decision = new_or_drop
            if defer_new is not None and decision == NEW and _poorly_linearised(P, active, z, R, defer_new):
                decision = DEFERRED  # deferred initialisation
            row["decision"][m] = decision
            if decision in (UPDATE, REJECTED):  # a sighting of a mapped landmark
                n_seen += 1
            if decision == REJECTED:
                n_rej += 1
                pairs.append((meas.inverse(x[:3], z)[0], x[3 + 2 * j : 5 + 2 * j].copy(), j))
            iterate = iterations > 1 and (
                iterate_when is None or (decision == UPDATE and _poorly_linearised(P, active, z, R, iterate_when))
            )
            cur = stats[j] if n_active > 0 else None
            if n_active > 0 and fej:  # the update's statistics with the first-estimates Jacobians
                nu = stats[j][0]
                _, Hx, Hl = meas.predict(fe[:3], fe[3 + 2 * j : 5 + 2 * j])
                H, S = _dense_H_S(Hx, Hl, j, P, R)
                stats[j] = (nu, S, H, float(nu @ np.linalg.solve(S, nu)))
            if n_active > 0:
                row["innov"][m] = stats[j][0]
                row["nis"][m] = stats[j][3]
            if decision == UPDATE:
                nu, S, H, d = stats[j]
                row["innov_nll"][m] = 0.5 * (d + math.log(np.linalg.det(S))) + LOG_2PI
                if iterate:  # from the current estimate's linearisation
                    nu, S, H, _ = cur
                    row["iterated"][m] = True
                x0 = x.copy()
                for _ in range(iterations - 1 if iterate else 0):  # iterated EKF: relinearise at the update
                    xi = x0 + P @ H.T @ np.linalg.solve(S, nu)
                    zh, Hx, Hl = meas.predict(xi[:3], xi[3 + 2 * j : 5 + 2 * j])
                    H, S = _dense_H_S(Hx, Hl, j, P, R)
                    dx = x0 - xi
                    dx[2] = wrap(dx[2])
                    nu = z - zh
                    nu[1] = wrap(nu[1])
                    nu = nu - H @ dx
                K = P @ H.T @ np.linalg.inv(S)
                x = x + K @ nu
                x[2] = wrap(x[2])
                A = np.eye(D) - K @ H
                P = A @ P @ A.T + K @ R @ K.T
                P = 0.5 * (P + P.T)
                row["slot"][m] = j
            elif decision == NEW:
                lm, Gx, Gz = meas.inverse(x[:3], z)
                i0 = 3 + 2 * free
                x[i0 : i0 + 2] = lm
                fe[i0 : i0 + 2] = lm
                Gfull = np.zeros((2, D))
                Gfull[:, :3] = Gx
                cross = Gfull @ P  # (2, D)
                P[i0 : i0 + 2, :] = cross
                P[:, i0 : i0 + 2] = cross.T
                P[i0 : i0 + 2, i0 : i0 + 2] = Gx @ P[:3, :3] @ Gx.T + Gz @ R @ Gz.T
                P = 0.5 * (P + P.T)
                active[free] = True
                ids[free] = zid if (assoc_mode == "known" and zid >= 0) else free
                row["slot"][m] = free
        fired = False
        if recover is not None:  # judge the frame; re-localise if the map is lost
            bad = n_rej >= recover.min_rejected and n_rej >= recover.reject_frac * n_seen
            if bad:
                bad_run += 1
                if bad_run >= recover.frames and len({jj for _, _, jj in pairs}) >= 2:
                    x, P = _relocalise(x, P, pairs, recover.pose_std)
                    fe[:3] = x[:3]
                    fired = True
            if fired or (n_seen > 0 and not bad):
                bad_run, pairs = 0, []
        out["recovered"].append(fired)
        out["pose"].append(x[:3].copy())
        out["pose_cov"].append(P[:3, :3].copy())
        for key in ("innov", "nis", "innov_nll", "decision", "slot", "iterated"):
            out[key].append(row[key])
        if store_cov:
            out["covs"].append(P.copy())
    res = {k: np.asarray(v) for k, v in out.items() if v}
    res.update(mean=x, cov=P, active=active, ids=ids)
    return res

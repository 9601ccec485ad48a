"""A plain EKF-SLAM in NumPy, written for speed: the comparator of the speed benchmarks.

Not a reference for the maths (that is :mod:`dslam.reference.numpy_ekf`, written for
clarity): this is what a careful NumPy user would write for one run. Every step
predicts (the pose block and the pose rows only, O(N)); every observation is an EKF
update on the five state entries it touches (P H^T from two column blocks, the
covariance update as one rank-2 outer product). Association is by landmark id (known),
a new id is initialised from the inverse measurement, an observation without an id is
skipped; no gate, no correction.

Shapes: steps as :class:`dslam.data.stream.Steps` (NumPy): dt (T,), u (T, U),
z (T, M, 2), z_mask (T, M), z_id (T, M). Returns the (T, 3) poses.
"""

from __future__ import annotations

import math

import numpy as np


def tuned_ekf_slam(steps, pose0, motion, meas, control_cov, meas_cov, pose_cov_rate, capacity: int):
    """Run it. ``motion``/``meas``: the NumPy models of :mod:`dslam.reference.models_np`;
    control_cov (U, U), meas_cov (2, 2), pose_cov_rate (3, 3) per second."""
    D = 3 + 2 * capacity
    x = np.zeros(D)
    x[:3] = pose0
    P = np.zeros((D, D))
    slot_of = {}
    T = steps.dt.shape[0]
    out = np.empty((T, 3))
    dt_all, u_all = np.asarray(steps.dt), np.asarray(steps.u)
    zm, zs, zi = np.asarray(steps.z_mask), np.asarray(steps.z), np.asarray(steps.z_id)
    has = zm.any(axis=1)
    R = np.asarray(meas_cov, float)
    Qu = np.asarray(control_cov, float)
    Qp = np.asarray(pose_cov_rate, float)
    n = 0  # slots in use
    for k in range(T):
        dt = float(dt_all[k])  # every step predicts, as the filter does (odometry increments need no dt)
        new, F, G = motion.step(x[:3], u_all[k], dt)
        x[:3] = new
        m = 3 + 2 * n
        Pxl = F @ P[:3, 3:m]
        P[:3, :3] = F @ P[:3, :3] @ F.T + G @ Qu @ G.T + Qp * dt
        P[:3, 3:m] = Pxl
        P[3:m, :3] = Pxl.T
        if has[k]:
            for j in np.nonzero(zm[k])[0]:
                z, lid = zs[k, j], int(zi[k, j])
                if lid < 0:  # no id: this comparator associates by id only
                    continue
                s = slot_of.get(lid)
                if s is None:
                    if n == capacity:
                        continue
                    s = slot_of[lid] = n
                    i = 3 + 2 * s
                    lm, Gx, Gz = meas.inverse(x[:3], z)
                    x[i : i + 2] = lm
                    m = 3 + 2 * n
                    cross = Gx @ P[:3, :m]
                    P[i : i + 2, :m] = cross
                    P[:m, i : i + 2] = cross.T
                    P[i : i + 2, i : i + 2] = Gx @ P[:3, :3] @ Gx.T + Gz @ R @ Gz.T
                    n += 1
                    continue
                i = 3 + 2 * s
                m = 3 + 2 * n
                zhat, Hx, Hl = meas.predict(x[:3], x[i : i + 2])
                nu = z - zhat
                nu[1] = (nu[1] + math.pi) % (2.0 * math.pi) - math.pi
                PHt = P[:m, :3] @ Hx.T + P[:m, i : i + 2] @ Hl.T  # (m, 2)
                S = Hx @ PHt[:3] + Hl @ PHt[i : i + 2] + R
                Kt = np.linalg.solve(S, PHt.T)  # (2, m) = K^T
                x[:m] += Kt.T @ nu
                P[:m, :m] -= PHt @ Kt
                P[:m, :m] = 0.5 * (P[:m, :m] + P[:m, :m].T)
                x[2] = (x[2] + math.pi) % (2.0 * math.pi) - math.pi
        out[k] = x[:3]
    return out

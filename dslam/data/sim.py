"""Built-in car-park-like simulator: the embedded default dataset (no files needed).

A car (Ackermann kinematics, the laser-carrying frame as its pose) follows a
closed loop of waypoints through the 15 beacons of the thesis's Table 5.1 by
pure pursuit, with 40 Hz odometry and a 5 Hz range-bearing laser (1-30 m,
180 degree field of view). Noise and systematic errors (steering bias, speed
scale error, range bias) are configurable; everything is drawn from one
explicit seed. Ground truth: every pose and every beacon.

The truth is integrated with the same discretisation the filter uses, so with
the true noise and no systematic error the filter's model is exact.
"""

from __future__ import annotations

import math

import numpy as np

from dslam.config import ConfigError
from dslam.data.stream import DataError, GroundTruth, Sequence, merge_events
from dslam.reference.models_np import AckermannNP, RangeBearingNP, SE2NP, UnicycleNP, wrap

#: Table 5.1 of the thesis (= estbeac of the car-park dataset) [m].
BEACONS = np.array(
    [
        (2.8953, -4.0353),
        (9.9489, 6.9239),
        (12.4595, -4.7855),
        (4.0361, 11.6744),
        (2.2772, 5.5880),
        (2.9600, 7.8134),
        (-3.6468, -2.1185),
        (2.8116, -14.2272),
        (1.9698, -23.4219),
        (-5.4175, -22.2045),
        (-4.6090, -14.1417),
        (-3.5045, -10.3083),
        (7.3714, 15.3067),
        (14.6249, 13.6736),
        (5.7161, 16.4315),
    ]
)

#: Closed loop between the beacon columns [m] (about 104 m long).
WAYPOINTS = np.array(
    [
        (-0.5, 2.0),
        (-0.5, -18.0),
        (2.0, -27.0),
        (7.0, -22.0),
        (7.5, -10.0),
        (7.0, 2.0),
        (11.0, 11.0),
        (10.0, 19.0),
        (2.0, 19.0),
        (-0.5, 10.0),
    ]
)

MAX_STEER = math.radians(30.0)
LOOKAHEAD = 4.0


def _lookahead_point(p, path, seg_hint):
    """Pure-pursuit target ``LOOKAHEAD`` ahead along the closed polyline from the
    projection of ``p`` onto the segments near ``seg_hint``. Returns (point, segment)."""
    n = len(path)
    best, best_d, best_s = seg_hint, math.inf, 0.0
    for i in (seg_hint, (seg_hint + 1) % n):
        a, b = path[i], path[(i + 1) % n]
        ab = b - a
        s = float(np.clip(np.dot(p - a, ab) / np.dot(ab, ab), 0.0, 1.0))
        d = float(np.linalg.norm(a + s * ab - p))
        if d < best_d:
            best, best_d, best_s = i, d, s
    i, s = best, best_s
    remaining = LOOKAHEAD
    while True:
        a, b = path[i], path[(i + 1) % n]
        seg_len = float(np.linalg.norm(b - a))
        left = (1.0 - s) * seg_len
        if left >= remaining:
            return a + (s + remaining / seg_len) * (b - a), best
        remaining -= left
        i, s = (i + 1) % n, 0.0


def drive(duration_s, speed, rate_hz, L, H, a, b):
    """Pure-pursuit controls along the waypoint loop.

    Returns (pose0 (3,), controls (K, 2) = true (v_e, alpha) per odometry tick).
    The controller steers the rear-axle centre toward the look-ahead point.
    """
    K = int(round(duration_s * rate_hz))
    dt = 1.0 / rate_hz
    model = AckermannNP(L, H, a, b)
    d0 = WAYPOINTS[1] - WAYPOINTS[0]
    phi0 = math.atan2(d0[1], d0[0])
    rear0 = WAYPOINTS[0]
    c, s = math.cos(phi0), math.sin(phi0)
    pose = np.array([rear0[0] + c * a - s * b, rear0[1] + s * a + c * b, phi0])
    pose0 = pose.copy()
    u = np.zeros((K, 2))
    seg = 0
    for k in range(K):
        c, s = math.cos(pose[2]), math.sin(pose[2])
        rear = pose[:2] - np.array([c * a - s * b, s * a + c * b])
        target, seg = _lookahead_point(rear, WAYPOINTS, seg)
        eta = wrap(math.atan2(target[1] - rear[1], target[0] - rear[0]) - pose[2])
        ld = max(float(np.linalg.norm(target - rear)), 1e-6)
        alpha = float(np.clip(math.atan2(2.0 * L * math.sin(eta), ld), -MAX_STEER, MAX_STEER))
        v_e = speed * (1.0 - math.tan(alpha) * H / L)
        u[k] = (v_e, alpha)
        pose, _, _ = model.step(pose, u[k], dt)
    return pose0, u


def beacons(twin_m=None) -> np.ndarray:
    """(L, 2) simulated landmarks: :data:`BEACONS`, and with ``twin_m`` (``sim.twin_beacons_m``)
    a twin of beacon i at ``twin_m`` from it in direction ``i`` times the golden angle."""
    if twin_m is None:
        return BEACONS.copy()
    ang = np.arange(len(BEACONS)) * math.pi * (3.0 - math.sqrt(5.0))
    return np.concatenate([BEACONS, BEACONS + twin_m * np.stack([np.cos(ang), np.sin(ang)], 1)])


def simulate(cfg, seed: int | None = None) -> Sequence:
    """Simulate one run from a :class:`dslam.config.schema.Config`.

    Uses ``cfg.sim`` (timing, noise, systematic errors), ``cfg.motion`` (which
    control convention to emit and the vehicle geometry) and ``cfg.sensor``
    (mounting). ``seed`` overrides ``cfg.sim.seed``.
    """
    sc, mc = cfg.sim, cfg.motion
    rng = np.random.default_rng(sc.seed if seed is None else seed)
    L, H, a, b = mc.wheelbase_m, mc.encoder_offset_m, mc.laser_forward_m, mc.laser_side_m
    rate = sc.odom_rate_hz
    dt = 1.0 / rate
    pose0, u_ack = drive(sc.duration_s, sc.speed_mps, rate, L, H, a, b)
    K = u_ack.shape[0]
    if K < 1:
        raise DataError(
            f"sim: sim.duration_s={sc.duration_s} at sim.odom_rate_hz={rate} is no odometry tick; "
            f"use at least {1.0 / rate:g} s"
        )
    t_odom = np.arange(K) * dt

    # true controls in the requested convention, integrated to the truth
    if mc.model == "ackermann":
        model, u_true = AckermannNP(L, H, a, b), u_ack
    elif mc.model == "unicycle":
        v_c = u_ack[:, 0] / (1.0 - np.tan(u_ack[:, 1]) * H / L)
        model, u_true = UnicycleNP(), np.stack([v_c, v_c * np.tan(u_ack[:, 1]) / L], axis=1)
    elif mc.model == "se2":
        ack = AckermannNP(L, H, a, b)
        u_true = np.zeros((K, 3))
        p = pose0.copy()
        for k in range(K):
            q, _, _ = ack.step(p, u_ack[k], dt)
            c, s = math.cos(p[2]), math.sin(p[2])
            dxy = q[:2] - p[:2]
            u_true[k] = (c * dxy[0] + s * dxy[1], -s * dxy[0] + c * dxy[1], wrap(q[2] - p[2]))
            p = q
        model = SE2NP()
    else:
        raise ValueError(f"motion.model: unknown model {mc.model!r}")
    U = u_true.shape[1]

    # laser frames on every (rate / laser_rate)-th odometry tick
    every = max(1, int(round(rate / sc.laser_rate_hz)))
    frame_ticks = np.arange(every, K + 1, every)
    frame_t = frame_ticks * dt

    # merge into the event stream (frames coincide with odometry ticks)
    # measured controls with systematic errors and noise
    std = np.asarray(sc.control_std, dtype=np.float64)
    if std.shape != (U,):
        raise ConfigError(f"sim.control_std has {std.size} entries; motion model {mc.model!r} needs {U}")
    std = std.copy()
    ang = U - 1  # the angular control: alpha, omega or dtheta
    std[ang] = math.radians(std[ang])
    u_meas = u_true.copy()
    if mc.model == "se2":
        u_meas[:, :2] *= 1.0 + sc.speed_scale_error
        u_meas[:, 2] += math.radians(sc.steer_bias_deg) * dt
    else:
        u_meas[:, 0] *= 1.0 + sc.speed_scale_error
        u_meas[:, 1] += math.radians(sc.steer_bias_deg)
    u_meas += rng.standard_normal(u_meas.shape) * std

    # true poses at the end of every tick (the stream's steps)
    poses = np.zeros((K, 3))
    p = pose0.copy()
    for k in range(K):
        p, _, _ = model.step(p, u_true[k], dt)
        poses[k] = p

    meas = RangeBearingNP(cfg.sensor.offset_x_m, cfg.sensor.offset_y_m, math.radians(cfg.sensor.bearing_offset_deg))
    half_fov = math.radians(sc.fov_deg) / 2.0
    lms_true = beacons(sc.twin_beacons_m)
    clutter_rng = np.random.default_rng([sc.seed if seed is None else seed, 1])
    frames, ids = [], []
    n_seen = 0
    for tick in frame_ticks:
        pose = poses[tick - 1]
        obs, oid = [], []
        for i, lm in enumerate(lms_true):
            zhat, _, _ = meas.predict(pose, lm)
            rel = wrap(zhat[1] - meas.boff)
            if sc.range_min_m <= zhat[0] <= sc.range_max_m and abs(rel) <= half_fov:
                obs.append(zhat)
                oid.append(i)
        obs = np.asarray(obs).reshape(-1, 2)
        if obs.shape[0]:
            noise = rng.standard_normal(obs.shape) * np.array([sc.range_std_m, math.radians(sc.bearing_std_deg)])
            obs = obs + noise
            obs[:, 0] += sc.range_bias_m
            obs[:, 1] = wrap(obs[:, 1])
        if sc.clutter_per_frame > 0:
            n_c = clutter_rng.poisson(sc.clutter_per_frame)
            rb = np.stack(
                [
                    clutter_rng.uniform(sc.range_min_m, sc.range_max_m, n_c),
                    wrap(meas.boff + clutter_rng.uniform(-half_fov, half_fov, n_c)),
                ],
                1,
            )
            obs = np.concatenate([obs, rb.reshape(-1, 2)])
            oid = oid + [-1] * n_c
        n_seen += obs.shape[0]
        frames.append(obs)
        ids.append(np.asarray(oid, dtype=np.int32))
    # every tick ends a step, also the last one where no frame falls on it
    steps, _ = merge_events(
        t_odom,
        u_meas,
        frame_t,
        frames,
        ids,
        extra_t=np.arange(1, K + 1) * dt,
        t0=0.0,
        max_obs=max([1] + [f.shape[0] for f in frames]),
    )
    assert steps.num_steps == K, (steps.num_steps, K)

    init_std = np.array(sc.init_std, dtype=np.float64)
    init_std[2] = math.radians(init_std[2])
    pose0_est = pose0 + rng.standard_normal(3) * init_std
    pose0_est[2] = wrap(pose0_est[2])
    truth = GroundTruth(
        pose=poses,
        pose_mask=np.ones(K, bool),
        heading_mask=np.ones(K, bool),
        landmarks=lms_true,
        landmark_ids=np.arange(len(lms_true)),
    )
    report = {
        "odometry": K,
        "frames": len(frames),
        "observations": n_seen,
        "seed": int(sc.seed if seed is None else seed),
    }
    return Sequence(
        name="sim",
        steps=steps,
        pose0=pose0_est,
        control=mc.model,
        truth=truth,
        report=report,
        meta={"true_pose0": pose0, "u_true": u_true},
    )

"""``dslam calibrate``: adapt a trained UTIAS model to one new log without any ground truth.

    dslam calibrate --config C --checkpoint K --data utias/MRCLAM_DatasetK/RobotN --out DIR

Only ``Barcodes.dat``, ``RobotN_Odometry.dat`` and ``RobotN_Measurement.dat`` are read: the
log is loaded from a private folder that links those three files and nothing else, so no
``*_Groundtruth.dat`` can be opened even where it exists (:func:`load_truth_free`).

Method (the criterion needs no truth; the association is known by barcode):

1. **Robust score** of a filter run (:func:`robust_score`): the innovation NLL of every update,
   and for every observation of an already mapped landmark that the filter did *not* use
   (rejected by the outlier gate, deferred, ambiguous, dropped) a fixed charge, the NLL an
   update at the gate would have (``0.5 gate`` plus the run's mean ``0.5 log det S + log 2 pi``);
   divided by the observations. A diverged filter rejects most observations, so it scores
   badly however small the few accepted innovations are (the plain innovation NLL, which
   counts updates only, prefers such a filter).
2. **Coarse-to-fine search** over the speed gain ``g_v``, the turn-rate gain ``g_w``
   (multipliers of the checkpoint's learned gains) and a command time shift ``d`` (the
   recorded commands moved ``d`` seconds later, whole 0.02 s steps), every stage one
   ``jax.vmap`` over :data:`POINTS` grid points of one compiled whole-log filter run
   (:data:`STAGES`): gains on a log grid 0.55-1.8 at ``d = 0``; then shifts -0.64..0.64 s
   with a 3 x 3 gain neighbourhood; then a fine gain/shift grid round the best.
3. **Gradient refinement** through the filter (optax Adam on the robust score) of the motion
   correction (gains, offsets, lag time constant) from the best grid point, the checkpoint's
   other parameters (noise, measurement correction, noise nets) as they were. The refined
   point is kept only if its score is lower than the grid's best.

The gains and offsets are written into the correction (same pytree structure as the
checkpoint, so ``dslam eval --config C --checkpoint DIR/checkpoint.eqx`` loads it). The time
shift cannot be a model parameter (a causal filter cannot advance commands that arrive late),
so it is a data-reading correction stored in the checkpoint header (``calibration.odom_shift_s``)
that :func:`dslam.learn.train.evaluate` adds to ``data.odom_shift_s``.

Outputs (atomic): ``DIR/checkpoint.eqx``, ``DIR/calibration.json`` (gains, shift, lag, noise,
the score and innovation NLL before and after, the search), ``DIR/calibration.png``.
"""

from __future__ import annotations

import contextlib
import io
import math
import os
import tempfile
import time
from pathlib import Path
from typing import Callable, Optional

import equinox as eqx
import jax
import jax.numpy as jnp
import numpy as np

from dslam.data import paths
from dslam.data.stream import DataError
from dslam.data.utias import DATASET, parse_spec
from dslam.filter.build import dtype_of
from dslam.filter.groups import group_steps, to_device
from dslam.filter.scan import run_filter
from dslam.filter.state import NEW, NONE, UPDATE
from dslam.io import atomic_write_bytes, write_json
from dslam.learn import checkpoint as ckpt
from dslam.learn.correction import learned_values
from dslam.learn.evaluation import eval_model
from dslam.models.base import has_correction
from dslam.pipeline.execute import enable_x64_if_needed
from dslam.pipeline.load import load_data

#: Grid points per batched run (every stage has this many, so one compiled function serves all).
POINTS = 81
#: Shortest log [s] and fewest landmark observations that calibration accepts.
MIN_DURATION_S = 60.0
MIN_OBSERVATIONS = 100
MIN_LANDMARKS = 3
GRID_DT = 0.02
#: Coarse gain grid (multipliers of the checkpoint's gains), 9 log-spaced values per control.
GAIN_GRID = np.geomspace(0.55, 1.8, 9)
#: Coarse shift grid [s] (multiples of 0.02 s).
SHIFT_GRID = 0.16 * np.arange(-4, 5)
#: Refinement: Adam steps and learning rate (on the correction's raw parameters).
REFINE_STEPS = 8
REFINE_LR = 0.01


class CalibrationError(DataError):
    """A log that cannot be calibrated (too short, no landmark sightings): exit status 2."""


# ------------------------------------------------------------------ data without truth
@contextlib.contextmanager
def truth_free_root(spec: str):
    """A temporary data root holding only ``Barcodes.dat``, ``RobotN_Odometry.dat`` and
    ``RobotN_Measurement.dat`` of ``spec`` (symlinks), set as ``DSLAM_DATA`` inside the block."""
    ds, robot = parse_spec(spec)
    src = paths.dataset_dir(f"{DATASET}/{ds}")
    names = ("Barcodes.dat", f"Robot{robot}_Odometry.dat", f"Robot{robot}_Measurement.dat")
    for n in names:
        paths.require_file(f"{DATASET}/{ds}", n)
    old = os.environ.get(paths.ENV_VAR)
    with tempfile.TemporaryDirectory(prefix="dslam_calib_") as tmp:
        dst = Path(tmp) / DATASET / ds
        dst.mkdir(parents=True)
        for n in names:
            (dst / n).symlink_to((src / n).resolve())
        os.environ[paths.ENV_VAR] = tmp
        try:
            yield tmp
        finally:
            if old is None:
                os.environ.pop(paths.ENV_VAR, None)
            else:
                os.environ[paths.ENV_VAR] = old


def load_truth_free(cfg, spec: str):
    """The log ``spec`` read from the three truth-free files only (see :func:`truth_free_root`)."""
    with truth_free_root(spec):
        seq = load_data(cfg, spec)
    return seq


def check_log(seq, spec: str) -> None:
    """CalibrationError for a log too short or with too few landmark sightings."""
    dur = float(seq.steps.t[-1] - seq.steps.t[0]) if seq.steps.num_steps else 0.0
    n_obs = int(np.asarray(seq.steps.z_mask).sum())
    ids = np.unique(np.asarray(seq.steps.z_id)[np.asarray(seq.steps.z_mask)])
    if dur < MIN_DURATION_S:
        raise CalibrationError(
            f"{spec}: the log is {dur:.1f} s long; calibration needs at least {MIN_DURATION_S:.0f} s "
            f"of odometry with landmark sightings (files RobotN_Odometry.dat / "
            f"RobotN_Measurement.dat); no checkpoint written"
        )
    if n_obs < MIN_OBSERVATIONS or ids.size < MIN_LANDMARKS:
        raise CalibrationError(
            f"{spec}: {n_obs} landmark observations of {ids.size} landmarks in "
            f"RobotN_Measurement.dat (after dropping robots' and unknown barcodes); calibration "
            f"needs at least {MIN_OBSERVATIONS} of {MIN_LANDMARKS} landmarks; no checkpoint written"
        )
    dt = np.asarray(seq.steps.dt)
    if not np.allclose(dt, GRID_DT, atol=1e-9):
        raise CalibrationError(f"{spec}: the steps are not on the {GRID_DT} s odometry grid (internal)")


def shift_controls(u: np.ndarray, d: float) -> np.ndarray:
    """Per-step commands (T, U) moved ``d`` seconds later (whole grid steps, ends held)."""
    n = int(round(d / GRID_DT))
    idx = np.clip(np.arange(u.shape[0]) - n, 0, u.shape[0] - 1)
    return u[idx]


# ------------------------------------------------------------------ the criterion
def robust_score(out, gate: float):
    """(score, innovation NLL per update, fraction of mapped-landmark observations not used) of one run.

    ``out``: StepOutputs. Observations counted: updates and every other decision except
    NEW (a first sighting has no innovation) and NONE (padding)."""
    dec = out.decision
    upd = dec == UPDATE
    counted = (dec != NONE) & (dec != NEW)
    n_upd = jnp.sum(upd)
    n_all = jnp.maximum(jnp.sum(counted), 1)
    nll_sum = jnp.sum(jnp.where(upd, out.innov_nll, 0.0))
    # the log-det part of an update's NLL (0.5 log det S + log 2 pi), averaged over the updates
    logdet_part = jnp.sum(jnp.where(upd, out.innov_nll - 0.5 * out.nis, 0.0)) / jnp.maximum(n_upd, 1)
    charge = 0.5 * gate + logdet_part
    n_unused = n_all - n_upd
    score = (nll_sum + n_unused * charge) / n_all
    return score, nll_sum / jnp.maximum(n_upd, 1), n_unused / n_all


def with_motion(model, gain_mult, log_tau=None, offset=None):
    """``model`` with its correction's control gains multiplied by ``gain_mult`` (U,) (and, if given,
    ``log_tau`` and ``offset`` (U,) set)."""
    c = model.correction
    g = 1.0 + c.u_gain
    c = eqx.tree_at(lambda x: x.u_gain, c, g * gain_mult - 1.0)
    if log_tau is not None and c.log_tau is not None:
        c = eqx.tree_at(lambda x: x.log_tau, c, log_tau)
    if offset is not None:
        c = eqx.tree_at(lambda x: x.u_offset, c, offset)
    return eqx.tree_at(lambda m: m.correction, model, c)


def _grouped_u(groups, u_steps):
    """Grouped (G, K, U) commands from per-step ones (T, U) with ``groups``' layout (padding 0)."""
    G, K = groups.dt.shape
    U = u_steps.shape[1]
    flat = np.zeros((G * K, U))
    flat[np.asarray(groups.sub_index)] = u_steps
    return flat.reshape(G, K, U)


class Searcher:
    """One compiled, vmapped whole-log run: scores of :data:`POINTS` (gain multipliers, shift) points."""

    def __init__(self, model, seq, cfg, log):
        self.dtype = dtype_of(cfg)
        self.model = model
        self.gate = float(cfg.assoc.outlier_gate) if cfg.assoc.outlier_gate is not None else 1e6
        steps = seq.steps
        if not cfg.noise.use_stream_cov:
            steps = steps._replace(u_cov=None, z_cov=None)
        self.u = np.asarray(steps.u, np.float64)
        self.groups_np = group_steps(steps)
        self.groups = to_device(self.groups_np, self.dtype)
        self.pose0 = jnp.asarray(seq.pose0, self.dtype)
        self._u_cache: dict = {}
        params, static = eqx.partition(model, eqx.is_array)
        groups, pose0, gate = self.groups, self.pose0, self.gate

        def one(p, gm, ug):
            m = with_motion(eqx.combine(p, static), gm)
            res = run_filter(m, groups._replace(u=ug), pose0)
            return robust_score(res.out, gate)

        self._batched = jax.jit(jax.vmap(one, in_axes=(None, 0, 0)))
        self._params = params
        t0 = time.perf_counter()
        self._compiled = self._batched.lower(
            params, jnp.ones((POINTS, 2), self.dtype), jnp.zeros((POINTS,) + self.groups.u.shape, self.dtype)
        ).compile()
        log(f"[calibrate] compiled the batched filter ({POINTS} points) in {time.perf_counter() - t0:.1f} s")

    def grouped_u(self, d: float):
        key = int(round(d / GRID_DT))
        if key not in self._u_cache:
            self._u_cache[key] = _grouped_u(self.groups_np, shift_controls(self.u, key * GRID_DT))
        return self._u_cache[key]

    def scores(self, points: np.ndarray) -> np.ndarray:
        """points (P <= POINTS, 3): (g_v mult, g_w mult, shift [s]) -> (P, 3) (score, NLL, unused fraction)."""
        P = points.shape[0]
        pts = np.concatenate([points, np.repeat(points[-1:], POINTS - P, axis=0)]) if P < POINTS else points
        gm = jnp.asarray(pts[:, :2], self.dtype)
        ug = jnp.asarray(np.stack([self.grouped_u(d) for d in pts[:, 2]]), self.dtype)
        s, nll, frac = self._compiled(self._params, gm, ug)
        out = np.stack([np.asarray(s, np.float64), np.asarray(nll, np.float64), np.asarray(frac, np.float64)], 1)
        out[~np.isfinite(out[:, 0]), 0] = np.inf
        return out[:P]


def _snap(d: float) -> float:
    return round(d / GRID_DT) * GRID_DT


def search(searcher: Searcher, log: Callable = print) -> dict:
    """The coarse-to-fine search (module docstring, step 2): best point and every stage's table."""
    stages = []
    t0 = time.perf_counter()
    # stage 1: gains at shift 0
    gv, gw = np.meshgrid(GAIN_GRID, GAIN_GRID, indexing="ij")
    pts = np.stack([gv.ravel(), gw.ravel(), np.zeros(gv.size)], 1)
    res = searcher.scores(pts)
    stages.append({"name": "gains", "points": pts.tolist(), "scores": res.tolist()})
    b = pts[int(np.argmin(res[:, 0]))]
    log(
        f"[calibrate] stage 1/3 gains: best g_v x{b[0]:.3f}, g_w x{b[1]:.3f} (score {res[:, 0].min():.3f}, "
        f"{100 * res[int(np.argmin(res[:, 0])), 2]:.0f} % of observations unused) [{time.perf_counter() - t0:.0f} s]"
    )
    # stage 2: shifts with a 3 x 3 gain neighbourhood (one coarse grid step either side)
    step = GAIN_GRID[1] / GAIN_GRID[0]
    nb = np.array([1 / step, 1.0, step])
    pts = np.array([[b[0] * a, b[1] * c, d] for d in SHIFT_GRID for a in nb for c in nb])
    res = searcher.scores(pts)
    stages.append({"name": "shift", "points": pts.tolist(), "scores": res.tolist()})
    b = pts[int(np.argmin(res[:, 0]))]
    log(
        f"[calibrate] stage 2/3 shift: best shift {b[2]:+.2f} s, g_v x{b[0]:.3f}, g_w x{b[1]:.3f} "
        f"(score {res[:, 0].min():.3f}) [{time.perf_counter() - t0:.0f} s]"
    )
    # stage 3: fine grid, gains x 1.035^{-1,0,1}, shifts +-0.08 s in 0.02 s steps
    fine = np.array([1 / 1.035, 1.0, 1.035])
    pts = np.array([[b[0] * a, b[1] * c, _snap(b[2] + 0.02 * k)] for k in range(-4, 5) for a in fine for c in fine])
    res = searcher.scores(pts)
    stages.append({"name": "fine", "points": pts.tolist(), "scores": res.tolist()})
    i = int(np.argmin(res[:, 0]))
    b = pts[i]
    log(
        f"[calibrate] stage 3/3 fine: best shift {b[2]:+.2f} s, g_v x{b[0]:.3f}, g_w x{b[1]:.3f} "
        f"(score {res[i, 0]:.3f}) [{time.perf_counter() - t0:.0f} s]"
    )
    return {"best": b, "best_score": res[i].tolist(), "stages": stages}


# ------------------------------------------------------------------ refinement
def refine(model, searcher: Searcher, best: np.ndarray, steps: int, lr: float, log: Callable = print):
    """Adam on the robust score of the motion correction (gain, offset, log tau) from the best grid
    point, its shift fixed. Returns (model, [(step, score)])."""
    import optax

    start = with_motion(model, jnp.asarray(best[:2], searcher.dtype))
    c = start.correction
    theta = {"u_gain": c.u_gain, "u_offset": c.u_offset}
    if c.log_tau is not None:
        theta["log_tau"] = c.log_tau
    ug = jnp.asarray(searcher.grouped_u(float(best[2])), searcher.dtype)
    groups = searcher.groups._replace(u=ug)
    params, static = eqx.partition(start, eqx.is_array)

    def put(p, th):
        m = eqx.combine(p, static)
        cc = m.correction
        for k, v in th.items():
            cc = eqx.tree_at(lambda x, k=k: getattr(x, k), cc, v)
        return eqx.tree_at(lambda mm: mm.correction, m, cc)

    def loss(th, p):
        res = run_filter(put(p, th), groups, searcher.pose0)
        return robust_score(res.out, searcher.gate)[0]

    opt = optax.adam(lr)
    state = opt.init(theta)

    @jax.jit
    def step_fn(th, st, p):
        val, g = jax.value_and_grad(loss)(th, p)
        g = jax.tree_util.tree_map(lambda x: jnp.where(jnp.isfinite(x), x, 0.0), g)
        upd, st = opt.update(g, st, th)
        return optax.apply_updates(th, upd), st, val

    hist = []
    t0 = time.perf_counter()
    best_th, best_val = theta, np.inf
    for k in range(steps):
        new, state, val = step_fn(theta, state, params)
        v = float(val)
        hist.append((k, v))
        if np.isfinite(v) and v < best_val:
            best_th, best_val = theta, v
        theta = new
        if k == 0:
            log(f"[calibrate] refinement: compiled the gradient in {time.perf_counter() - t0:.1f} s")
        if k % 4 == 3 or k == steps - 1:
            log(f"[calibrate] refinement step {k + 1}/{steps}: score {v:.4f} [{time.perf_counter() - t0:.0f} s]")
    final = float(jax.jit(loss)(theta, params))
    hist.append((steps, final))
    if np.isfinite(final) and final < best_val:
        best_th, best_val = theta, final
    return put(params, best_th), hist, best_val


# ------------------------------------------------------------------ the command
def _single_run(model, searcher: Searcher, d: float):
    ug = jnp.asarray(searcher.grouped_u(d), searcher.dtype)
    res = eqx.filter_jit(lambda m: run_filter(m, searcher.groups._replace(u=ug), searcher.pose0))(model)
    s, nll, frac = robust_score(res.out, searcher.gate)
    return np.asarray(res.out.pose, np.float64), float(s), float(nll), float(frac)


def _motion_values(model) -> dict:
    lv = learned_values(model)
    return {"motion": lv.get("motion"), "lag_tau_s": lv.get("lag_tau_s"), "noise": lv.get("noise")}


def plot_calibration(path, stage1: dict, stage2: dict, traj_before, traj_after, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 3, figsize=(15, 4.6))
    p = np.asarray(stage1["points"])
    s = np.asarray(stage1["scores"])[:, 0]
    n = int(round(math.sqrt(p.shape[0])))
    im = ax[0].imshow(
        np.clip(s, None, np.nanpercentile(s[np.isfinite(s)], 90)).reshape(n, n).T,
        origin="lower",
        extent=(0, n, 0, n),
        aspect="auto",
        cmap="viridis",
    )
    ax[0].set_xticks(np.arange(n) + 0.5, [f"{x:.2f}" for x in p[::n, 0]], rotation=60)
    ax[0].set_yticks(np.arange(n) + 0.5, [f"{x:.2f}" for x in p[:n, 1]])
    ax[0].set_xlabel("speed gain multiplier")
    ax[0].set_ylabel("turn-rate gain multiplier")
    ax[0].set_title("robust innovation score, stage 1")
    fig.colorbar(im, ax=ax[0])
    p2 = np.asarray(stage2["points"])
    s2 = np.asarray(stage2["scores"])[:, 0]
    ds = np.unique(p2[:, 2])
    ax[1].plot(ds, [s2[p2[:, 2] == d].min() for d in ds], "o-")
    ax[1].set_xlabel("command shift [s] (commands moved later)")
    ax[1].set_ylabel("best score at that shift")
    ax[1].set_title("stage 2")
    ax[2].plot(traj_before[:, 0], traj_before[:, 1], lw=0.8, label="before (checkpoint)")
    ax[2].plot(traj_after[:, 0], traj_after[:, 1], lw=0.8, label="after calibration")
    ax[2].set_aspect("equal")
    ax[2].legend()
    ax[2].set_title("trajectory in the start frame (no truth)")
    fig.suptitle(title)
    fig.tight_layout()
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=100)
    plt.close(fig)
    atomic_write_bytes(path, buf.getvalue())


def calibrate(
    cfg,
    checkpoint_path,
    spec: Optional[str] = None,
    out_dir=None,
    log: Callable = print,
    refine_steps: int = REFINE_STEPS,
) -> dict:
    """Everything ``dslam calibrate`` does (module docstring); returns the calibration.json dict."""
    t_start = time.perf_counter()
    enable_x64_if_needed(cfg)
    spec = spec or cfg.data.spec
    if not (spec.startswith("utias/")):
        raise DataError(f"dslam calibrate: supports UTIAS MRCLAM logs (utias/MRCLAM_DatasetK/RobotN), got {spec!r}")
    model, header, ck_cfg = eval_model(cfg, checkpoint_path)
    if not has_correction(model) or model.correction.u_gain is None:
        raise ckpt.CheckpointError(f"{checkpoint_path}: the model has no motion correction (net.motion) to calibrate")
    seq = load_truth_free(cfg, spec)
    check_log(seq, spec)
    dur = float(seq.steps.t[-1] - seq.steps.t[0])
    log(
        f"[calibrate] {spec}: {dur:.0f} s, {seq.steps.num_steps} steps, {int(seq.steps.z_mask.sum())} landmark "
        f"observations (read: Barcodes.dat, Robot{spec.rsplit('Robot', 1)[1]}_Odometry.dat, _Measurement.dat)"
    )
    searcher = Searcher(model, seq, cfg, log)
    traj0, s0, nll0, frac0 = _single_run(model, searcher, 0.0)
    log(
        f"[calibrate] before: score {s0:.3f}, innovation NLL {nll0:.3f} per update, {100 * frac0:.1f} % of "
        f"mapped-landmark observations unused"
    )
    found = search(searcher, log)
    best = found["best"]
    grid_model = with_motion(model, jnp.asarray(best[:2], searcher.dtype))
    grid_score = float(found["best_score"][0])
    hist = []
    new_model = grid_model
    if refine_steps > 0:
        ref_model, hist, ref_score = refine(model, searcher, best, refine_steps, REFINE_LR, log)
        if ref_score < grid_score:
            new_model = ref_model
        else:
            log("[calibrate] refinement did not lower the score: the grid point is kept")
    traj1, s1, nll1, frac1 = _single_run(new_model, searcher, float(best[2]))
    log(f"[calibrate] after: score {s1:.3f}, innovation NLL {nll1:.3f} per update, {100 * frac1:.1f} % unused")
    # the checkpoint: the checkpoint's own model skeleton with the new correction
    _, trained, _ = ckpt.load_model(checkpoint_path)
    cast = lambda t: jax.tree_util.tree_map(  # noqa: E731
        lambda x: x.astype(trained.correction.u_gain.dtype) if eqx.is_inexact_array(x) else x, t
    )
    out_model = eqx.tree_at(lambda m: m.correction, trained, cast(new_model.correction))
    shift = float(_snap(best[2]))
    before, after = _motion_values(model), _motion_values(new_model)
    report = {
        "data": spec,
        "checkpoint": str(checkpoint_path),
        "config": cfg.name,
        "files_read": [
            "Barcodes.dat",
            f"Robot{spec.rsplit('Robot', 1)[1]}_Odometry.dat",
            f"Robot{spec.rsplit('Robot', 1)[1]}_Measurement.dat",
        ],
        "duration_s": dur,
        "observations": int(seq.steps.z_mask.sum()),
        "odom_shift_s": shift,
        "gain_multiplier": {
            "v": float(after["motion"]["v"]["gain"] / before["motion"]["v"]["gain"]),
            "omega": float(after["motion"]["omega"]["gain"] / before["motion"]["omega"]["gain"]),
        },
        "grid_best": {"v": float(best[0]), "omega": float(best[1]), "shift_s": float(best[2]), "score": grid_score},
        "before": dict(before, score=s0, innovation_nll=nll0, unused_fraction=frac0),
        "after": dict(after, score=s1, innovation_nll=nll1, unused_fraction=frac1),
        "refinement": [{"step": int(k), "score": float(v)} for k, v in hist],
        "search": found["stages"],
        "runtime_s": None,
    }
    out = Path(out_dir) if out_dir is not None else Path(cfg.output.root) / cfg.name / "calibrate"
    out.mkdir(parents=True, exist_ok=True)
    report["runtime_s"] = time.perf_counter() - t_start
    head = {k: v for k, v in header.items() if k not in ("format", "has_opt_state", "has_key")}
    head["calibration"] = {
        "odom_shift_s": shift,
        "data": spec,
        "from_checkpoint": str(checkpoint_path),
        "score_before": s0,
        "score_after": s1,
    }
    ckpt.save(out / ckpt.BEST, head, out_model)
    write_json(out / "calibration.json", report)
    if cfg.output.plots:
        plot_calibration(
            out / "calibration.png",
            found["stages"][0],
            found["stages"][1],
            traj0,
            traj1,
            f"dslam calibrate {spec}: shift {shift:+.2f} s, gains x{report['gain_multiplier']['v']:.3f} "
            f"/ x{report['gain_multiplier']['omega']:.3f}",
        )
    log(
        f"[calibrate] gains v x{report['gain_multiplier']['v']:.3f} ({before['motion']['v']['gain']:.3f} -> "
        f"{after['motion']['v']['gain']:.3f}), omega x{report['gain_multiplier']['omega']:.3f} "
        f"({before['motion']['omega']['gain']:.3f} -> {after['motion']['omega']['gain']:.3f}), command shift "
        f"{shift:+.2f} s, lag {before['lag_tau_s']:.3f} -> {after['lag_tau_s']:.3f} s"
    )
    log(
        f"[calibrate] wrote {out}/ (checkpoint.eqx, calibration.json{', calibration.png' if cfg.output.plots else ''}) "
        f"in {report['runtime_s']:.0f} s"
    )
    return report

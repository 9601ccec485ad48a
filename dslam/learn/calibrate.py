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
2. **Search** over a command scale ``(m_v, m_w)`` and a command time shift ``d``, applied to the
   recorded commands *before* the checkpoint's learned correction (multiplied, then moved ``d``
   seconds later in whole 0.02 s steps): the learned gains, offsets, lag and residual net then
   see the commands as they were trained on, so a robot whose commands are off by a scale and a
   delay is undone exactly by the inverse scale and shift. Every stage is batches of
   :data:`CHUNK` points of one compiled, ``jax.vmap``-ed filter run, one batch after another
   from one Python thread (docs/known_problems.md: two threads deadlocked inside XLA:CPU):
   (a) a profile over the shift on the first :data:`COARSE_WINDOW_S` s (every coarse shift
   with a coarse gain grid: the gain that fits best at a wrong shift is biased, so the two are
   searched jointly), (b) the full coarse gain grid at the best shift (same window), (c) a local
   pattern search on the whole log (the full 3 x 3 x 3 neighbourhood, diagonal moves included,
   re-centred until the centre is best) at two step sizes (:data:`LOCAL_STEPS`).
3. **Gradient refinement** (optional, ``--refine-steps N``; none by default): optax Adam through
   the filter on the robust score of the correction's gains, offsets and lag time constant at the
   best point; kept only if it lowers the score.

The command scale and shift are data-reading corrections stored in the checkpoint header
(``calibration.odom_scale``, ``calibration.odom_shift_s``) that :func:`dslam.learn.train.evaluate`
applies (``data.odom_scale`` multiplied, ``data.odom_shift_s`` added); the model in
``DIR/checkpoint.eqx`` is the checkpoint's (with the refined correction if refined), so
``dslam eval --config C --checkpoint DIR/checkpoint.eqx`` loads it. ``calibration.json`` reports
the effective gains on the recorded commands (the scale times the correction's affine gain).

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
from dslam.filter.build import dtype_of, fit_known_capacity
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

#: Points per compiled batched run; a stage's points are run CHUNK at a time, the last chunk padded.
CHUNK = 27
#: Shortest log [s] and fewest landmark observations that calibration accepts.
MIN_DURATION_S = 60.0
MIN_OBSERVATIONS = 100
MIN_LANDMARKS = 3
GRID_DT = 0.02
#: Coarse gain grid (multipliers of the recorded commands), 9 log-spaced values per control, centre 1.
GAIN_GRID = np.geomspace(1 / 1.8, 1.8, 9)
#: Coarse shift grid [s] (multiples of 0.02 s).
SHIFT_GRID = 0.16 * np.arange(-4, 5)
#: The profile stage's gain grid (every other value of GAIN_GRID) at every shift of SHIFT_GRID.
PROFILE_GAINS = GAIN_GRID[::2]
#: The coarse stages run on the first COARSE_WINDOW_S seconds of the log (the whole log if shorter):
#: their grid steps (16 % in a gain, 0.16 s) are far coarser than what that much data resolves.
COARSE_WINDOW_S = 500.0
#: Local stages, on the whole log: the 3 x 3 x 3 neighbourhood (gains x step^{-1,0,1}, shift +-
#: shift step) of the best point, re-centred on its best until the centre is best, for each
#: (gain step, shift step [s]) of LOCAL_STEPS in turn. LOCAL_PASSES only caps a stage (a few
#: seconds a pass on a 1500 s log): 4 stopped a walk that was still descending.
LOCAL_STEPS = ((1.04, 0.06), (1.01, 0.02))
LOCAL_PASSES = 15
#: Refinement: Adam steps and learning rate (on the correction's raw parameters); 0 = none.
REFINE_STEPS = 0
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


def _cut(steps, n: int):
    """The first ``n`` steps of ``steps`` (every per-step field cut; None fields stay None)."""
    return steps._replace(**{f: v[:n] for f, v in steps._asdict().items() if v is not None})


class Searcher:
    """Scores of (command scale, shift) points: one compiled, vmapped run of the filter over the
    first ``n_steps`` steps of the log (all of it by default), evaluated :data:`CHUNK` points at a
    time.

    A point (m_v, m_w, d) runs the checkpoint's model on the recorded commands multiplied by
    (m_v, m_w) and moved d seconds later (:func:`shift_controls`, on the whole log before the cut):
    the calibration acts on the data, upstream of the learned correction (its gains, offsets,
    lag and residual net see the commands as the training robots' would be)."""

    def __init__(self, model, seq, cfg, log, n_steps: Optional[int] = None, compile_now: bool = True):
        self.dtype = dtype_of(cfg)
        self.model = model
        self.gate = float(cfg.assoc.outlier_gate) if cfg.assoc.outlier_gate is not None else 1e6
        steps = seq.steps
        if not cfg.noise.use_stream_cov:
            steps = steps._replace(u_cov=None, z_cov=None)
        self.u_full = np.asarray(steps.u, np.float64)
        self.n_steps = steps.num_steps if n_steps is None else int(min(n_steps, steps.num_steps))
        self.duration_s = float(np.sum(np.asarray(steps.dt)[: self.n_steps]))
        steps = _cut(steps, self.n_steps)
        self.groups_np = group_steps(steps)
        self.groups = to_device(self.groups_np, self.dtype)
        self.pose0 = jnp.asarray(seq.pose0, self.dtype)
        self._u_cache: dict = {}
        self._log = log
        params, static = eqx.partition(model, eqx.is_array)
        gate = self.gate
        # the log is an argument, not a constant of the compiled function (no constant folding of
        # the whole log at compile time; logs of the same shape share the compiled function)
        data = (self.groups._replace(u=None), self.pose0)

        def one(p, data, ug):
            groups, pose0 = data
            res = run_filter(eqx.combine(p, static), groups._replace(u=ug), pose0)
            return robust_score(res.out, gate)

        def single(p, data, ug):
            groups, pose0 = data
            res = run_filter(eqx.combine(p, static), groups._replace(u=ug), pose0)
            return res.out.pose, robust_score(res.out, gate)

        self._data = data
        self._batched = jax.jit(jax.vmap(one, in_axes=(None, None, 0)))
        self._single = jax.jit(single)
        self._params = params
        self._compiled = None
        self._single_c = None
        if compile_now:
            self.compile()

    def compile(self):
        """Compile the batched run (:data:`CHUNK` points); returns the seconds it took."""
        t0 = time.perf_counter()
        self._compiled = self._batched.lower(
            self._params, self._data, jnp.zeros((CHUNK,) + self.groups.u.shape, self.dtype)
        ).compile()
        dt = time.perf_counter() - t0
        self._log(
            f"[calibrate] compiled the batched filter ({CHUNK} points, {self.duration_s:.0f} s of log) in {dt:.1f} s"
        )
        return dt

    def compile_single(self):
        """Compile the one-point run (:meth:`run_one`)."""
        u = jnp.zeros(self.groups.u.shape, self.dtype)
        self._single_c = self._single.lower(self._params, self._data, u).compile()

    def grouped_u(self, scale, d: float) -> np.ndarray:
        """(G, K, U) commands scaled by ``scale`` (U,) and shifted ``d`` s (snapped to the grid)."""
        key = int(round(d / GRID_DT))
        if key not in self._u_cache:
            u = shift_controls(self.u_full, key * GRID_DT)[: self.n_steps]
            self._u_cache[key] = _grouped_u(self.groups_np, u)
        return self._u_cache[key] * np.asarray(scale, np.float64)[None, None, :]

    def scores(self, points: np.ndarray) -> np.ndarray:
        """points (P, 3): (m_v, m_w, shift [s]) -> (P, 3) (score, NLL, unused fraction)."""
        P = points.shape[0]
        n = -(-P // CHUNK) * CHUNK
        pts = np.concatenate([points, np.repeat(points[-1:], n - P, axis=0)]) if P < n else points
        chunks = [pts[i : i + CHUNK] for i in range(0, n, CHUNK)]

        def run(c):
            ug = jnp.asarray(np.stack([self.grouped_u(p[:2], p[2]) for p in c]), self.dtype)
            s, nll, frac = self._compiled(self._params, self._data, ug)
            return np.stack([np.asarray(s, np.float64), np.asarray(nll, np.float64), np.asarray(frac, np.float64)], 1)

        out = np.concatenate([run(c) for c in chunks])
        out[~np.isfinite(out[:, 0]), 0] = np.inf
        return out[:P]

    def run_one(self, model, scale, d: float):
        """(poses (G, K, 3) as NumPy, score, NLL, unused fraction) of ``model`` at one point."""
        params = eqx.filter(model, eqx.is_array)
        f = self._single_c if self._single_c is not None else self._single
        pose, (s, nll, frac) = f(params, self._data, jnp.asarray(self.grouped_u(scale, d), self.dtype))
        return np.asarray(pose, np.float64), float(s), float(nll), float(frac)


def _snap(d: float) -> float:
    return round(d / GRID_DT) * GRID_DT


def _best(pts: np.ndarray, res: np.ndarray):
    i = int(np.argmin(res[:, 0]))
    return i, pts[i].copy()


def search(coarse, fine, log: Callable = print) -> dict:
    """The search of the module docstring, step 2. ``coarse`` / ``fine``: objects with a
    ``scores(points (P, 3)) -> (P, 3)`` method (:class:`Searcher` on the coarse window and on the
    whole log). Returns the best point (m_v, m_w, d), its scores and every stage's table."""
    stages = []
    t0 = time.perf_counter()

    def stage(name, ev, pts):
        res = ev.scores(pts)
        i, b = _best(pts, res)
        stages.append({"name": name, "points": pts.tolist(), "scores": res.tolist()})
        log(
            f"[calibrate] {name}: best m_v x{b[0]:.3f}, m_w x{b[1]:.3f}, shift {b[2]:+.2f} s (score {res[i, 0]:.4f}, "
            f"{100 * res[i, 2]:.0f} % of observations unused) [{time.perf_counter() - t0:.0f} s]"
        )
        return i, b, res

    def gains_at(d):
        gv, gw = np.meshgrid(GAIN_GRID, GAIN_GRID, indexing="ij")
        return np.stack([gv.ravel(), gw.ravel(), np.full(gv.size, d)], 1)

    # 1. profile over the shift (window): at every coarse shift a coarse gain grid, so that each
    #    shift is judged with gains near its own best (a gain found at a wrong shift is biased: a
    #    misaligned command explains less of the motion, so the gain and the shift are searched
    #    jointly, not one after the other)
    gv, gw, dd = np.meshgrid(PROFILE_GAINS, PROFILE_GAINS, SHIFT_GRID, indexing="ij")
    _, b, _ = stage("coarse profile (gains x shifts)", coarse, np.stack([gv.ravel(), gw.ravel(), dd.ravel()], 1))
    # 2. the whole coarse gain grid at that shift (window)
    gv, gw = np.meshgrid(GAIN_GRID, GAIN_GRID, indexing="ij")
    _, b, _ = stage(
        f"coarse gains (shift {b[2]:+.2f} s)", coarse, np.stack([gv.ravel(), gw.ravel(), np.full(gv.size, b[2])], 1)
    )
    # 3. local pattern search on the whole log: the full 3 x 3 x 3 neighbourhood (diagonal moves
    #    too, so a valley along which the gains and the shift trade off is followed)
    i = 0
    res = None
    for gstep, dstep in LOCAL_STEPS:
        g3 = np.array([1 / gstep, 1.0, gstep])
        for k in range(LOCAL_PASSES):
            nbh = [(a, c, j) for a in g3 for c in g3 for j in (-dstep, 0.0, dstep)]
            nbh.sort(key=lambda t: (t[0] != 1.0) + (t[1] != 1.0) + (t[2] != 0.0))  # the centre first
            pts = np.array([[b[0] * a, b[1] * c, _snap(b[2] + j)] for a, c, j in nbh])
            i, b, res = stage(f"local (x{gstep}, {dstep:.2f} s), pass {k + 1}", fine, pts)
            if i == 0:
                break
        else:
            log(f"[calibrate] local (x{gstep}): stopped at the cap of {LOCAL_PASSES} passes, still moving")
            stages[-1]["stopped_at_cap"] = True
    return {"best": b, "best_score": res[i].tolist(), "stages": stages, "search_s": time.perf_counter() - t0}


# ------------------------------------------------------------------ refinement
def refine(model, searcher: Searcher, best: np.ndarray, steps: int, lr: float, log: Callable = print):
    """Adam on the robust score of the motion correction (gain, offset, log tau) at the best grid
    point (its command scale and shift fixed). Returns (model, [(step, score)], best score)."""
    import optax

    c = model.correction
    theta = {"u_gain": c.u_gain, "u_offset": c.u_offset}
    if c.log_tau is not None:
        theta["log_tau"] = c.log_tau
    ug = jnp.asarray(searcher.grouped_u(best[:2], float(best[2])), searcher.dtype)
    groups = searcher.groups._replace(u=ug)
    params, static = eqx.partition(model, eqx.is_array)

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
    final = searcher.run_one(put(params, theta), best[:2], float(best[2]))[1]
    hist.append((steps, final))
    if np.isfinite(final) and final < best_val:
        best_th, best_val = theta, final
    return put(params, best_th), hist, best_val


# ------------------------------------------------------------------ the command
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
    ax[0].set_title("robust innovation score, coarse gains")
    fig.colorbar(im, ax=ax[0])
    p2 = np.asarray(stage2["points"])
    s2 = np.asarray(stage2["scores"])[:, 0]
    ds = np.unique(p2[:, 2])
    ax[1].plot(ds, [s2[p2[:, 2] == d].min() for d in ds], "o-")
    ax[1].set_xlabel("command shift [s] (commands moved later)")
    ax[1].set_ylabel("best score at that shift")
    ax[1].set_title("coarse profile over the shift (first window)")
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
        hint = (
            " (for a Victoria Park graph, scripts/studies/victoria_park_scale_select.py chooses an odometry "
            "scale by the same kind of truth-free score: docs/victoria_park.md, Rule 7)"
            if spec.strip().startswith("victoria_park/")
            else ""
        )
        raise DataError(
            f"dslam calibrate: supports UTIAS MRCLAM logs (utias/MRCLAM_DatasetK/RobotN), got {spec!r}{hint}"
        )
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
    # known association: no slot beyond the log's landmark ids (as dslam run / eval do; the
    # checkpoint written below keeps the trained model's capacity)
    model = fit_known_capacity(model, seq.steps.z_id, seq.steps.z_mask)
    # the coarse window and the whole log: two compiled functions, compiled one after the other
    n_win = int(np.searchsorted(np.asarray(seq.steps.t) - float(seq.steps.t[0]), COARSE_WINDOW_S)) + 1
    fine = Searcher(model, seq, cfg, log, compile_now=False)
    coarse = fine if n_win >= seq.steps.num_steps else Searcher(model, seq, cfg, log, n_steps=n_win, compile_now=False)
    for searcher in {id(e): e for e in (coarse, fine)}.values():
        searcher.compile()
    fine.compile_single()
    found = search(coarse, fine, log)
    best = found["best"]
    scale, shift = best[:2].astype(np.float64), float(_snap(best[2]))
    grid_score = float(found["best_score"][0])
    hist = []
    new_model = model
    if refine_steps > 0:
        ref_model, hist, ref_score = refine(model, fine, best, refine_steps, REFINE_LR, log)
        if ref_score < grid_score:
            new_model = ref_model
        else:
            log("[calibrate] refinement did not lower the score: the grid point is kept")
    traj0, s0, nll0, frac0 = fine.run_one(model, np.ones(2), 0.0)
    traj1, s1, nll1, frac1 = fine.run_one(new_model, scale, shift)
    log(
        f"[calibrate] before: score {s0:.4f}, innovation NLL {nll0:.3f} per update, {100 * frac0:.1f} % of "
        f"mapped-landmark observations unused"
    )
    log(f"[calibrate] after: score {s1:.4f}, innovation NLL {nll1:.3f} per update, {100 * frac1:.1f} % unused")
    # the checkpoint: the checkpoint's own model skeleton with the new correction
    _, trained, _ = ckpt.load_model(checkpoint_path)
    cast = lambda t: jax.tree_util.tree_map(  # noqa: E731
        lambda x: x.astype(trained.correction.u_gain.dtype) if eqx.is_inexact_array(x) else x, t
    )
    out_model = eqx.tree_at(lambda m: m.correction, trained, cast(new_model.correction))
    before = _motion_values(model)
    after = _motion_values(with_motion(new_model, jnp.asarray(scale, fine.dtype)))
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
        "odom_scale": [float(x) for x in scale],
        "gain_multiplier": {
            "v": float(after["motion"]["v"]["gain"] / before["motion"]["v"]["gain"]),
            "omega": float(after["motion"]["omega"]["gain"] / before["motion"]["omega"]["gain"]),
        },
        "grid_best": {"v": float(best[0]), "omega": float(best[1]), "shift_s": float(best[2]), "score": grid_score},
        "before": dict(before, score=s0, innovation_nll=nll0, unused_fraction=frac0),
        "after": dict(after, score=s1, innovation_nll=nll1, unused_fraction=frac1),
        "refinement": [{"step": int(k), "score": float(v)} for k, v in hist],
        "search": found["stages"],
        "search_s": found["search_s"],
        "runtime_s": None,
    }
    out = Path(out_dir) if out_dir is not None else Path(cfg.output.root) / cfg.name / "calibrate"
    out.mkdir(parents=True, exist_ok=True)
    report["runtime_s"] = time.perf_counter() - t_start
    head = {k: v for k, v in header.items() if k not in ("format", "has_opt_state", "has_key")}
    head["calibration"] = {
        "odom_shift_s": shift,
        "odom_scale": [float(x) for x in scale],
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
            [st for st in found["stages"] if st["name"].startswith("coarse gains")][-1],
            [st for st in found["stages"] if st["name"].startswith("coarse profile")][-1],
            traj0,
            traj1,
            f"dslam calibrate {spec}: shift {shift:+.2f} s, gains x{report['gain_multiplier']['v']:.3f} "
            f"/ x{report['gain_multiplier']['omega']:.3f}",
        )
    log(
        f"[calibrate] gains v x{report['gain_multiplier']['v']:.3f} ({before['motion']['v']['gain']:.3f} -> "
        f"{after['motion']['v']['gain']:.3f}), omega x{report['gain_multiplier']['omega']:.3f} "
        f"({before['motion']['omega']['gain']:.3f} -> {after['motion']['omega']['gain']:.3f}), command shift "
        f"{shift:+.2f} s (recorded commands read x{scale[0]:.3f} / x{scale[1]:.3f}, {shift:+.2f} s later), "
        f"lag {before['lag_tau_s']:.3f} -> {after['lag_tau_s']:.3f} s"
    )
    log(
        f"[calibrate] wrote {out}/ (checkpoint.eqx, calibration.json{', calibration.png' if cfg.output.plots else ''}) "
        f"in {report['runtime_s']:.0f} s"
    )
    return report

"""Rule 7 of docs/victoria_park.md: an odometry scale for the learned Victoria Park model, chosen
without the reference.

The learned model (candidate B3's checkpoint, not retrained) is run on ``victoria_park/full`` with
every odometry increment's (dx, dy) multiplied by ``s_t`` and dtheta by ``s_r``, over Rule 7's
grid. Each point is scored by Rule 2 (the contaminated-Gaussian innovation NLL per observation of a
mapped landmark) on the training part (the first 70 % of the steps); the lowest wins, and it is
adopted only if its Rule 2 score on the validation part (the last 30 %) is also lower than the
unscaled model's. The reference numbers are computed for the report after the choice.

With ``--apply`` and an adopted winner, the learned checkpoint (``--learned``) is written as the
base checkpoint's weights with the scale in its header (``calibration.odom_scale``), which
``dslam eval`` applies to the data it reads. The base (``--base``) is candidate B3's checkpoint;
after retraining (``dslam train configs/victoria_park_learned.yaml``) pass the new checkpoint as
``--base`` (a base that already carries a calibration is refused).

    DSLAM_DATA=... python scripts/studies/victoria_park_scale_select.py [--apply] [--base CK]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

LEARNED = "configs/victoria_park_learned.yaml"
BASE = "results/victoria_park_variants/B3/checkpoint.eqx"
#: Rule 7's grid: s_t 0.980 .. 1.020 and s_r 0.970 .. 1.070, steps of 0.005
GRID_T = np.round(np.arange(0.980, 1.020 + 1e-9, 0.005), 3)
GRID_R = np.round(np.arange(0.970, 1.070 + 1e-9, 0.005), 3)


def rule2_parts(result, val_start: int, c0: float) -> tuple[float, float]:
    """Rule 2's score per observation over the steps < ``val_start`` and over the steps >= it."""
    from victoria_park_report import rule2_over

    late = np.arange(np.shape(result.out.decision)[0]) >= val_start
    return rule2_over(result, ~late, c0), rule2_over(result, late, c0)


def write_calibrated(base, learned, win: dict, unscaled: dict) -> dict:
    """Write ``learned``: the checkpoint ``base`` (weights and header) with Rule 7's winner ``win``
    in its header (``calibration``); ``unscaled`` is the (1, 1) row. Returns the calibration."""
    from dslam.learn import checkpoint as ckpt

    header, trained, _ = ckpt.load_model(base)
    head = {k: v for k, v in header.items() if k not in ("format", "has_opt_state", "has_key")}
    head["calibration"] = {
        "odom_scale": [win["s_t"], win["s_r"]],
        "odom_shift_s": 0.0,
        "data": "victoria_park/full",
        "method": "Rule 7 of docs/victoria_park.md (scripts/studies/victoria_park_scale_select.py)",
        "from_checkpoint": str(base),
        "train_score_before": unscaled["train_score"],
        "train_score_after": win["train_score"],
        "val_score_before": unscaled["val_score"],
        "val_score_after": win["val_score"],
    }
    ckpt.save(learned, head, trained)
    return head["calibration"]


def choose(rows: list) -> dict:
    """Rule 7: the lowest training-part score (a tie goes to the point nearer (1, 1))."""
    return min(rows, key=lambda r: (r["train_score"], abs(r["s_t"] - 1) + abs(r["s_r"] - 1)))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--base", default=BASE, help="the checkpoint whose weights are kept (candidate B3)")
    # where Rule 7 wrote its checkpoint; since Rule 8 the shipped model is B3s (results/victoria_park_rule8.md)
    ap.add_argument("--learned", default="results/victoria_park_variants/B3_rule7/checkpoint.eqx")
    ap.add_argument("--apply", action="store_true", help="write --learned if the winner is adopted")
    ap.add_argument("--out", default="results/victoria_park_scale.md")
    ap.add_argument("--grid", default=None, help="'T1,T2,..;R1,R2,..' instead of Rule 7's grid (tests)")
    args = ap.parse_args(argv)

    import dataclasses

    import jax
    import jax.numpy as jnp

    from dslam.config import load_config
    from dslam.data.victoria_park import scale_increments
    from dslam.experiments.run import enable_x64_if_needed, load_data, summarize
    from dslam.filter.build import dtype_of, fit_known_capacity
    from dslam.io import command_line, write_report
    from dslam.learn.train import eval_model, split_points
    from dslam.pipeline.execute import compile_filter, prepare_stream
    from victoria_park_report import C0, REFERENCE_COLUMNS, reference_cells

    cmd = command_line("python scripts/studies/victoria_park_scale_select.py", argv)
    # Rule 7 starts from the odometry as in the file (the learned config reads it scaled since Rule 8)
    cfg = load_config(LEARNED, ["data.odom_scale=[1.0,1.0]"])
    enable_x64_if_needed(cfg)
    seq = load_data(cfg)
    tc = cfg.train
    _, val_start, _ = split_points(seq.steps.num_steps, tc.train_fraction, tc.val_fraction, tc.test_fraction)
    model, base_header, _ = eval_model(cfg, args.base)
    if base_header.get("calibration"):
        raise SystemExit(
            f"victoria_park_scale_select: {args.base} already carries a calibration "
            f"({base_header['calibration'].get('odom_scale')}): pass the uncalibrated checkpoint as --base"
        )
    dtype = dtype_of(cfg)
    model = fit_known_capacity(model, seq.steps.z_id, seq.steps.z_mask).astype(dtype)
    if args.grid:
        gt, gr = args.grid.split(";")
        grid_t, grid_r = [float(x) for x in gt.split(",")], [float(x) for x in gr.split(",")]
    else:
        grid_t, grid_r = [float(x) for x in GRID_T], [float(x) for x in GRID_R]
    points = [(1.0, 1.0)] + [(a, b) for a in grid_t for b in grid_r if (a, b) != (1.0, 1.0)]

    def stream(scale):
        u, ucov = scale_increments(seq.steps.u, seq.steps.u_cov, scale)
        return prepare_stream(seq.steps._replace(u=u, u_cov=ucov), dtype, cfg.noise.use_stream_cov)

    pose0 = jnp.asarray(seq.pose0, dtype)
    fn, compile_s = compile_filter(model, stream((1.0, 1.0)), pose0)
    print(f"[rule7] compiled in {compile_s:.1f} s; {len(points)} points, validation from step {val_start}", flush=True)
    rows, results = [], {}
    t0 = time.perf_counter()
    for i, sc in enumerate(points):
        res = jax.block_until_ready(fn(model, stream(sc), pose0))
        tr, va = rule2_parts(res, val_start, C0)
        ok = bool(np.isfinite(np.asarray(res.out.pose)).all()) and np.isfinite(tr)
        rows.append({"s_t": sc[0], "s_r": sc[1], "train_score": tr if ok else float("inf"), "val_score": va})
        if sc == (1.0, 1.0):
            results[sc] = res
        if (i + 1) % 20 == 0 or i + 1 == len(points):
            print(f"[rule7] {i + 1}/{len(points)} points ({time.perf_counter() - t0:.0f} s)", flush=True)
    base = rows[0]
    win = choose(rows)
    adopted = win["val_score"] < base["val_score"] and (win["s_t"], win["s_r"]) != (1.0, 1.0)

    # the reference, after the choice (for the report only)
    def against_reference(sc):
        s2 = dataclasses.replace(seq, steps=seq.steps._replace(u=scale_increments(seq.steps.u, None, sc)[0]))
        s = summarize(s2, results[sc], 0.0, 0.0, assoc_mode=cfg.assoc.mode)
        return {k: s.get(k) for k in REFERENCE_COLUMNS}

    results[(win["s_t"], win["s_r"])] = fn(model, stream((win["s_t"], win["s_r"])), pose0)
    ref_base, ref_win = against_reference((1.0, 1.0)), against_reference((win["s_t"], win["s_r"]))
    if args.apply and adopted:
        cal = write_calibrated(args.base, args.learned, win, base)
        print(f"[rule7] wrote {args.learned} with calibration.odom_scale {cal['odom_scale']}")

    lines = [
        "# Victoria Park: the odometry scale of Rule 7 (docs/victoria_park.md)",
        "",
        f"Command: `DSLAM_DATA=... {cmd}`. Model: `{args.base}` (candidate B3, not retrained), "
        f"`{LEARNED}`, `victoria_park/full` (known association). A point multiplies every odometry "
        "increment's dx, dy by s_t and dθ by s_r. Score: Rule 2 (C0 = 9.438) per observation of a "
        f"mapped landmark, over the training part (steps < {val_start}) and the validation part "
        "(steps >= it), the filter run from the start; lower is better. The reference columns were "
        "computed after the choice and did not enter it.",
        "",
        f"- Grid: s_t {grid_t[0]:.3f} .. {grid_t[-1]:.3f}, s_r {grid_r[0]:.3f} .. {grid_r[-1]:.3f} "
        f"({len(points)} points).",
        f"- Winner (lowest training score): s_t = {win['s_t']:.3f}, s_r = {win['s_r']:.3f}: training "
        f"{win['train_score']:.4f} (unscaled {base['train_score']:.4f}), validation {win['val_score']:.4f} "
        f"(unscaled {base['val_score']:.4f}).",
        f"- Adopted: **{'yes' if adopted else 'no'}** (the validation score must also be lower than the "
        "unscaled model's)" + (f"; written to `{args.learned}`." if args.apply and adopted else "."),
        "",
        "| | s_t | s_r | training score | validation score | reference pose RMSE [m] | pose max [m] | map RMSE [m] |",
        "|---|---|---|---|---|---|---|---|",
        f"| unscaled | 1.000 | 1.000 | {base['train_score']:.4f} | {base['val_score']:.4f} | "
        f"{reference_cells(ref_base)} |",
        f"| winner | {win['s_t']:.3f} | {win['s_r']:.3f} | {win['train_score']:.4f} | {win['val_score']:.4f} | "
        f"{reference_cells(ref_win)} |",
        "",
        "Training-part score of every point (rows s_t, columns s_r):",
        "",
        "| s_t \\ s_r | " + " | ".join(f"{b:.3f}" for b in grid_r) + " |",
        "|---|" + "---|" * len(grid_r),
    ]
    by = {(r["s_t"], r["s_r"]): r for r in rows}
    for a in grid_t:
        lines.append(f"| {a:.3f} | " + " | ".join(f"{by[(a, b)]['train_score']:.4f}" for b in grid_r) + " |")
    data = {
        "command": cmd,
        "base_checkpoint": str(args.base),
        "val_start": int(val_start),
        "rows": rows,
        "winner": win,
        "adopted": adopted,
        "applied": bool(args.apply and adopted),
        "reference_unscaled": ref_base,
        "reference_winner": ref_win,
    }
    write_report(args.out, lines, data)
    print(f"[rule7] winner s_t={win['s_t']:.3f} s_r={win['s_r']:.3f}; adopted: {adopted}; report {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

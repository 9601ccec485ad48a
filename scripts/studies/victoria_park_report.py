"""Victoria Park against the batch reference: the untrained configs, the learned candidates
(trained with the innovation likelihood alone) and the one the selection rule picks.

    DSLAM_DATA=../shared/datasets python scripts/studies/victoria_park_report.py [--train]

Writes ``results/victoria_park.md`` (+ ``.json``: the aggregate numbers only, nothing row by
row from the reference) and ``results/victoria_park.png`` (reference vs estimate: paths and
maps). The candidates of docs/victoria_park.md are ``configs/victoria_park_learned.yaml`` with
the overrides of :data:`CANDIDATES`; their run folders are ``--runs/<key>/`` (committed:
``checkpoint.eqx``, ``train_summary.json``, ``config.yaml``); ``--train`` trains the missing
ones there (``dslam train`` of that config and overrides). The rule (docs/victoria_park.md,
Rule 2, a revision written after the first rule failed): the lowest held-out score of
:func:`rule2_score` (the contaminated-Gaussian innovation NLL per observation of a mapped
landmark over the last 30 % of the log, the filter run from the start, C0 = 9.438); the
reference numbers are reported, never used to choose. The script checks that the winner is the
committed ``configs/victoria_park_learned.yaml`` (its run is ``results/victoria_park_learned/``).

Both scores are computed here for every row (the untrained ones too) from the filter's own
innovations over the steps >= the validation start: Rule 1's mean ``innov_nll`` per update
(for A-D it equals their ``best_loss``) and Rule 2's (for the candidates trained with the
robust loss it equals their ``best_loss``). Forward times are whole-run
wall-clock seconds of one call after compiling, on whatever machine ran this (the shared
2-core machine was loaded when the committed report was written: compare, do not quote).
"""

from __future__ import annotations

import argparse
import os
import sys
from pathlib import Path

import numpy as np

LEARNED = "configs/victoria_park_learned.yaml"
#: every key a candidate sets, so that a candidate does not depend on what the learned config holds
_BASE = {
    # the candidates of Rules 1-2 were trained and scored on the odometry as in the file (the
    # learned config reads it with Rule 7's scale since Rules 7-8)
    "data.odom_scale": "[1.0,1.0]",
    "filter.fej": "true",
    "filter.iterations": "1",
    "net.hetero": "false",
    "net.width": "32",
    "net.depth": "2",
    "train.lr": "0.03",
    "net.motion": "false",
    "net.affine": "both",
    "net.residual": "true",
    "loss.innovation_outlier_nll": "null",
    "filter.iterate_when": "null",
    "assoc.defer_new": "null",
    "train.epochs": "12",
    "train.patience": "4",
}
#: Rule 2's outlier cost (docs/victoria_park.md): C0 = gate / 2 + log((range_max - range_min) 2 pi)
C0 = 9.438
_ROBUST = {"loss.innovation_outlier_nll": str(C0)}
#: (key, label, overrides of _BASE) -- the candidates of docs/victoria_park.md
CANDIDATES = [
    ("A", "FEJ, noise learned", {}),
    ("B", "FEJ + heteroscedastic noise (nets 32x2, lr 0.03)", {"net.hetero": "true"}),
    (
        "Bs",
        "FEJ + heteroscedastic noise (nets 8x1, lr 0.01)",
        {"net.hetero": "true", "net.width": "8", "net.depth": "1", "train.lr": "0.01"},
    ),
    ("C", "standard EKF, noise learned", {"filter.fej": "false"}),
    ("D", "iterated EKF (3 linearisations), noise learned", {"filter.fej": "false", "filter.iterations": "3"}),
    (
        "E",
        "FEJ + affine odometry correction (gain, offset on dx, dy, dθ)",
        {"net.motion": "true", "net.residual": "false", "train.lr": "0.002"},
    ),
    # Rule 2's candidates: trained and early-stopped with the robust innovation loss
    ("A2", "FEJ, noise learned, robust loss", dict(_ROBUST)),
    ("B2", "FEJ + heteroscedastic noise (nets 32x2, lr 0.03), robust loss", {"net.hetero": "true", **_ROBUST}),
    ("C2", "standard EKF, noise learned, robust loss", {"filter.fej": "false", **_ROBUST}),
    # round 3 (docs/victoria_park.md): B2 trained longer; B2 iterating its poorly linearised updates
    (
        "B3",
        "B2 trained longer (30 epochs, patience 8), robust loss",
        {"net.hetero": "true", **_ROBUST, "train.epochs": "30", "train.patience": "8"},
    ),
    (
        "B2i",
        "B2 + iterated update where poorly linearised (3 linearisations, iterate_when 1.0), robust loss",
        {"net.hetero": "true", **_ROBUST, "filter.iterations": "3", "filter.iterate_when": "1.0"},
    ),
]
#: why a candidate of ``--missing`` has no checkpoint (what its training reported)
MISSING_WHY = {
    "E": "NaN in the validation run after epoch 1, at train.lr 0.03 and at 0.002",
    "B2i": "NaN or a covariance not positive definite in the validation run after epoch 1",
}
#: (label, config, overrides) of the untrained rows
UNTRAINED = [
    ("configs/victoria_park.yaml: the file's information matrices, standard EKF", "configs/victoria_park.yaml", []),
    (
        "start point (issue 26): FEJ, control std [0.02 m, 0.01 m, 1.0°], range 0.3 m, bearing 1.5°",
        LEARNED,
        ["filter.fej=true", "data.odom_scale=[1.0,1.0]"],
    ),
    ("start point, standard EKF", LEARNED, ["filter.fej=false", "data.odom_scale=[1.0,1.0]"]),
    (
        "start point, iterated EKF (3 linearisations)",
        LEARNED,
        ["filter.fej=false", "filter.iterations=3", "data.odom_scale=[1.0,1.0]"],
    ),
]


def fmt(v, p: int = 3) -> str:
    """A report cell: ``v`` to ``p`` decimals, or a dash for a missing value."""
    return "–" if v is None else f"{v:.{p}f}"


def overrides_of(key: str) -> list:
    ov = dict(_BASE)
    ov.update(next(c for c in CANDIDATES if c[0] == key)[2])
    return [f"{k}={v}" for k, v in ov.items()]


def heldout_nll(seq, result, val_start: int) -> float:
    """Rule 1: mean innovation NLL of the updates at steps >= ``val_start`` (the validation part)."""
    from dslam.filter.state import UPDATE

    dec = np.asarray(result.out.decision)
    nll = np.asarray(result.out.innov_nll, np.float64)
    upd = (dec == UPDATE) & (np.arange(dec.shape[0]) >= val_start)[:, None]
    return float(nll[upd].mean())


#: keys Rule 3 of docs/victoria_park.md chooses for noassoc (the gates are unused with the known
#: association; assoc.defer_new defers no observation of victoria_park/full)
#: (Rules 5 and 6 added the deferral switch and the gating inflation: not adopted, at their defaults)
RULE3_KEYS = (
    "assoc.gate",
    "assoc.new_gate",
    "assoc.defer_new",
    "assoc.defer_new_known",
    "assoc.gate_inflation_range_m",
    "assoc.gate_inflation_bearing_deg",
)
#: the gate Rule 2's eps was fixed with (assoc.gate of every candidate; Rule 3 may change the learned
#: config's gate for noassoc, not C0)
RULE2_GATE = 5.99


def outlier_nll_of(cfg) -> float:
    """Rule 2's C0: -log(eps / A), eps = exp(-RULE2_GATE / 2), A = the config's range span x 2 pi."""
    import math

    return RULE2_GATE / 2 + math.log((cfg.sensor.range_max_m - cfg.sensor.range_min_m) * 2 * math.pi)


def rule2_over(result, steps_mask, c0: float = C0) -> float:
    """Rule 2's score per observation of a mapped landmark over the steps where ``steps_mask`` (T,)
    holds (:func:`dslam.learn.losses.robust_innovation_nll`)."""
    from dslam.learn.losses import robust_innovation_nll

    dec = np.asarray(result.out.decision)
    s, n = robust_innovation_nll(dec, np.asarray(result.out.innov_nll, np.float64), steps_mask, c0)
    return float(s) / max(float(n), 1.0)


def rule2_score(result, val_start: int, c0: float = C0) -> float:
    """Rule 2: the contaminated-Gaussian innovation NLL per observation of a mapped landmark at
    steps >= ``val_start``."""
    return rule2_over(result, np.arange(np.shape(result.out.decision)[0]) >= val_start, c0)


#: the reference columns of the Rule 7 and Rule 8 reports (pose RMSE, pose max, map RMSE)
REFERENCE_COLUMNS = ("reference_pose_rmse_m", "reference_pose_max_m", "reference_map_rmse_m")


def reference_cells(summary: dict) -> str:
    """``summary``'s :data:`REFERENCE_COLUMNS` as markdown table cells ("a | b | c")."""
    return " | ".join(fmt(summary.get(k)) for k in REFERENCE_COLUMNS)


def run_row(cfg, seq, checkpoint=None):
    """(summary, result, final map) of ``cfg`` (with ``checkpoint``'s model) on ``seq``; a checkpoint's
    calibration (Rule 7's odometry scale) is read into the data as ``dslam eval`` does."""
    from dslam.experiments.run import execute, final_map, load_data, summarize

    model = None
    if checkpoint is not None:
        from dslam.learn.evaluation import calibrated_config
        from dslam.learn.train import eval_model

        model, header, _ = eval_model(cfg, checkpoint)
        cal = calibrated_config(cfg, header, print)
        if cal.data != cfg.data:
            cfg, seq = cal, load_data(cal, seq.name)
    res, rt, ct = execute(cfg, seq, model=model)
    s = summarize(seq, res, rt, ct, assoc_mode=cfg.assoc.mode)
    if model is not None:
        from dslam.learn.correction import learned_values

        s["learned"] = learned_values(model)
        s["calibration"] = header.get("calibration")
    return s, res, final_map(res)


def figure(path, seq, rows: dict) -> None:
    """Reference vs estimate: paths (left) and maps (right), the learned and the start point."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from dslam.io import save_figure

    ref = seq.reference
    fig, axes = plt.subplots(1, 2, figsize=(14, 7))
    for ax in axes:
        ax.plot(
            ref.pose[ref.pose_mask, 0],
            ref.pose[ref.pose_mask, 1],
            "-",
            color="tab:green",
            lw=1.4,
            label="batch reference path" if ax is axes[0] else None,
        )
    styles = [("tab:blue", "-", 1.0), ("0.45", "--", 0.8)]
    for (label, (s, res, (lms, _, ids))), (c, ls, lw) in zip(rows.items(), styles):
        pose = np.asarray(res.out.pose)
        axes[0].plot(
            pose[:, 0], pose[:, 1], ls, color=c, lw=lw, label=f"{label}: pose RMSE {s['reference_pose_rmse_m']:.2f} m"
        )
        axes[1].plot(
            lms[:, 0],
            lms[:, 1],
            "o",
            mfc="none",
            color=c,
            ms=5,
            label=f"{label}: map RMSE {s['reference_map_rmse_m']:.2f} m",
        )
        row_of = {int(v): i for i, v in enumerate(ref.landmark_ids)}
        for p, i in zip(lms, ids):
            j = row_of.get(int(i))
            if j is not None:
                axes[1].plot([p[0], ref.landmarks[j, 0]], [p[1], ref.landmarks[j, 1]], "-", color=c, lw=0.6)
    axes[1].plot(ref.landmarks[:, 0], ref.landmarks[:, 1], "x", color="tab:green", ms=6, label="batch reference map")
    for ax, t in zip(axes, ["paths", "maps (lines: each landmark to its reference, by id)"]):
        ax.set_aspect("equal")
        ax.grid(alpha=0.3)
        ax.set_xlabel("x [m]")
        ax.set_ylabel("y [m]")
        ax.set_title(f"Victoria Park: {t}")
        ax.legend(loc="upper left", fontsize=8)
    save_figure(fig, path)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--runs", default="results/victoria_park_variants")
    ap.add_argument("--learned-run", default="results/victoria_park_learned")
    ap.add_argument("--train", action="store_true", help="train the candidates whose run folder is missing")
    ap.add_argument(
        "--missing",
        nargs="*",
        default=[],
        help="candidates (keys) whose training stopped without a checkpoint: listed as such, left out of the rule",
    )
    ap.add_argument("--out", default="results/victoria_park.md")
    args = ap.parse_args(argv)
    from dslam.config import config_hash, flat_keys, load_config
    from dslam.experiments.run import enable_x64_if_needed, load_data
    from dslam.io import command_line, write_report
    from dslam.learn.train import split_points

    cmd = command_line("python scripts/studies/victoria_park_report.py", argv)
    learned_cfg = load_config(LEARNED)
    enable_x64_if_needed(learned_cfg)
    # the candidates' data: the odometry as in the file (_BASE); the learned config's own below
    seq = load_data(load_config(LEARNED, ["data.odom_scale=[1.0,1.0]"]))
    if seq.reference is None:
        raise SystemExit(
            f"victoria_park_report: {seq.meta.get('reference_status')}: this report scores against the batch reference"
        )
    tc = learned_cfg.train
    _, val_start, _ = split_points(seq.steps.num_steps, tc.train_fraction, tc.val_fraction, tc.test_fraction)

    runs = Path(args.runs)
    cand = []
    missing = []
    for key, label, _ in CANDIDATES:
        cfg = load_config(LEARNED, overrides_of(key))
        run = runs / key
        if key in args.missing:
            missing.append((key, label))
            continue
        if not (run / "checkpoint.eqx").is_file():
            if not args.train:
                raise SystemExit(
                    f"victoria_park_report: {run}/checkpoint.eqx is missing: run with --train "
                    f"(dslam train {LEARNED} {' '.join('--set ' + o for o in overrides_of(key))} "
                    f"--out {run})"
                )
            from dslam.learn.train import train

            train(cfg, out_dir=run)
            (run / "last.eqx").unlink(missing_ok=True)
        import json

        ts = json.loads((run / "train_summary.json").read_text())
        cand.append(
            {
                "key": key,
                "label": label,
                "cfg": cfg,
                "run": run,
                "best_loss": ts["best_loss"],
                "best_epoch": ts["best_epoch"],
                "epochs_done": ts["epochs_done"],
            }
        )
    c0 = outlier_nll_of(learned_cfg)
    if abs(c0 - C0) > 5e-4 or learned_cfg.loss.innovation_outlier_nll != C0:
        raise SystemExit(
            f"victoria_park_report: C0 of {LEARNED} is {c0:.4f} (loss.innovation_outlier_nll "
            f"{learned_cfg.loss.innovation_outlier_nll}), Rule 2 fixed {C0}"
        )

    rows = []
    for label, config, ov in UNTRAINED:
        cfg = load_config(config, ov + ["output.plots=false"])
        s, res, mp = run_row(cfg, seq)
        rows.append(
            {
                "label": label,
                "kind": "untrained",
                "summary": s,
                "nll": heldout_nll(seq, res, val_start),
                "rule2": rule2_score(res, val_start),
                "res": res,
                "map": mp,
            }
        )
        print(f"[vp] {label}: {s['reference_pose_rmse_m']:.3f} m / {s['reference_map_rmse_m']:.3f} m", flush=True)
    for c in cand:
        s, res, mp = run_row(c["cfg"], seq, c["run"] / "checkpoint.eqx")
        rows.append(
            {
                "label": f"{c['key']}: {c['label']}",
                "kind": "candidate",
                "summary": s,
                "cand": c,
                "nll": heldout_nll(seq, res, val_start),
                "rule2": rule2_score(res, val_start),
                "res": res,
                "map": mp,
            }
        )
        c["rule2"] = rows[-1]["rule2"]
        print(f"[vp] {c['key']}: {s['reference_pose_rmse_m']:.3f} m / {s['reference_map_rmse_m']:.3f} m", flush=True)
    winner = min(cand, key=lambda c: c["rule2"])  # list order breaks a tie
    fw, fl = flat_keys(winner["cfg"]), flat_keys(learned_cfg)
    # the gates of Rule 3 (noassoc only: the known association ignores them) may differ
    # and the odometry scale of Rules 7-8 (data.odom_scale) is read on top of the Rule 2 winner's recipe
    same = all(
        fw[k] == fl[k]
        for k in fl
        if not k.startswith(("name", "output.")) and k not in RULE3_KEYS and k != "data.odom_scale"
    )
    print(
        f"[vp] Rule 2: lowest held-out robust innovation NLL: {winner['key']} ({winner['rule2']:.4f}); "
        f"configs/victoria_park_learned.yaml is {'that candidate' if same else 'NOT that candidate'}",
        flush=True,
    )
    learned_ck = Path(args.learned_run) / "checkpoint.eqx"
    import filecmp

    win_row = next(r for r in rows if r.get("cand") is winner)
    if same and filecmp.cmp(learned_ck, winner["run"] / "checkpoint.eqx", shallow=False):
        s_l, res_l, mp_l = win_row["summary"], win_row["res"], win_row["map"]  # the same model
    else:
        s_l, res_l, mp_l = run_row(learned_cfg, load_data(learned_cfg), learned_ck)
    noassoc = []
    for mode in ("nn", "jcbb"):
        try:
            cfg = load_config(LEARNED, [f"assoc.mode={mode}", "output.plots=false"])
        except Exception as exc:  # jcbb: not in this branch yet
            noassoc.append({"mode": mode, "error": str(exc).splitlines()[0]})
            continue
        sq = load_data(cfg, "victoria_park/noassoc")
        s, _, _ = run_row(cfg, sq, learned_ck)
        noassoc.append({"mode": mode, "summary": s})

    f = fmt
    lines = [
        "# Victoria Park against the batch reference",
        "",
        f"Command: `DSLAM_DATA=... {cmd}`. The reference is the batch maximum a posteriori solution of the "
        "whole graph (`batch_reference_*.csv`, datasets README); it is not ground truth, and it enters "
        "neither training nor selection (docs/victoria_park.md). Known association "
        f"(`victoria_park/full`, {seq.steps.num_steps} steps, 151 landmarks); the map paired by landmark id. "
        f"Held-out scores, over steps {val_start}-{seq.steps.num_steps - 1} (the last 30 %, the filter run "
        "from the start; lower is better): Rule 1, the mean innovation NLL per update (the first "
        "selection score, which failed); Rule 2, the contaminated-Gaussian innovation NLL per "
        f"observation (C0 = {C0}; the selection score, a revision written after Rule 1 failed: "
        "docs/victoria_park.md). "
        "Forward: one whole run after compiling, wall clock"
        + (
            f" (load average {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs when the report was written)"
            if hasattr(os, "getloadavg")
            else ""
        )
        + "; scripts/bench/bench.py times it properly.",
        "",
        "Targets (issue 26, known association): pose RMSE ≤ 1.0 m, map RMSE ≤ 1.5 m, forward ≤ 0.3 s.",
        "",
        "| variant | trained | Rule 1 score | Rule 2 score | pose RMSE [m] | pose max [m] | "
        "pose RMSE aligned [m] | heading RMSE [°] | map RMSE [m] | map max [m] | NIS mean | forward [s] |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        s = r["summary"]
        tr = (
            "no"
            if r["kind"] == "untrained"
            else (
                f"epoch {r['cand']['best_epoch']} of {r['cand']['epochs_done']}"
                + (" **(chosen)**" if r["cand"] is winner else "")
            )
        )
        lines.append(
            f"| {r['label']} | {tr} | {f(r['nll'])} | {f(r['rule2'])} | {f(s['reference_pose_rmse_m'])} | "
            f"{f(s['reference_pose_max_m'], 2)} | {f(s['reference_pose_aligned_rmse_m'])} | "
            f"{f(s['reference_heading_rmse_deg'], 2)} | {f(s['reference_map_rmse_m'])} | "
            f"{f(s['reference_map_max_m'], 2)} | {f(s['nis_mean'], 2)} | {f(s['runtime_s'], 2)} |"
        )
    for key, label in missing:
        why = MISSING_WHY.get(key, "NaN in the validation run")
        lines.append(
            f"| {key}: {label} | training stopped without a checkpoint: {why} (left out of the rule) "
            "| | | | | | | | | | |"
        )
    lines += [
        "",
        f"Selection (Rule 2 of docs/victoria_park.md, applied by this script): **{winner['key']}** has the "
        f"lowest Rule 2 score ({winner['rule2']:.4f}); `configs/victoria_park_learned.yaml` "
        f"{'is that candidate' if same else 'is NOT that candidate (fix the config)'} "
        f"(config hash {config_hash(learned_cfg)}, run `{args.learned_run}/`).",
        "",
        "## The learned config",
        "",
        f"`dslam eval --config {LEARNED} --checkpoint {learned_ck} --data victoria_park/full`:",
        "",
        f"- pose RMSE {f(s_l['reference_pose_rmse_m'])} m against the reference (max "
        f"{f(s_l['reference_pose_max_m'], 2)} m; target ≤ 1.0 m: "
        f"{'met' if s_l['reference_pose_rmse_m'] <= 1.0 else 'not met'})",
        f"- map RMSE {f(s_l['reference_map_rmse_m'])} m ({s_l['reference_landmarks_matched']} of 151 by id; "
        f"target ≤ 1.5 m: {'met' if s_l['reference_map_rmse_m'] <= 1.5 else 'not met'})",
        f"- learned: `{s_l['learned']}`",
        (
            f"- odometry scale read into the data (Rule 7 of docs/victoria_park.md, "
            f"`results/victoria_park_scale.md`): dx, dy x{s_l['calibration']['odom_scale'][0]:.3f}, "
            f"dθ x{s_l['calibration']['odom_scale'][1]:.3f} (checkpoint header `calibration`)"
            if s_l.get("calibration")
            else f"- odometry read with data.odom_scale = {list(learned_cfg.data.odom_scale)} (the config's; "
            "Rules 7-8 of docs/victoria_park.md: `results/victoria_park_scale.md`, `results/victoria_park_rule8.md`); "
            "the model is B3's recipe trained on data read so (candidate B3s)"
        ),
        "",
        "![paths and maps](victoria_park.png)",
        "",
        "## Without association (`victoria_park/noassoc`), the same learned model",
        "",
        "| assoc.mode | pose RMSE [m] | pose max [m] | map RMSE [m] (matched within 5 m) | "
        "reference landmarks within 5 m | other estimated landmarks | forward [s] |",
        "|---|---|---|---|---|---|---|",
    ]
    for n in noassoc:
        if "error" in n:
            lines.append(f"| {n['mode']} | not available here: {n['error']} | | | | | |")
            continue
        s = n["summary"]
        lines.append(
            f"| {n['mode']} | {f(s['reference_pose_rmse_m'])} | {f(s['reference_pose_max_m'], 2)} | "
            f"{f(s['reference_map_rmse_m'])} | {s['reference_landmarks_matched']} of 151 | "
            f"{s['reference_landmarks_spurious']} | {f(s['runtime_s'], 2)} |"
        )
    figure(
        Path(args.out).with_suffix(".png"),
        seq,
        {"learned": (s_l, res_l, mp_l), "start point": (rows[1]["summary"], rows[1]["res"], rows[1]["map"])},
    )
    keep = (
        "reference_pose_rmse_m",
        "reference_pose_max_m",
        "reference_pose_aligned_rmse_m",
        "reference_heading_rmse_deg",
        "reference_map_rmse_m",
        "reference_map_max_m",
        "reference_landmarks_matched",
        "reference_landmarks_spurious",
        "nis_mean",
        "runtime_s",
    )
    data = {
        "command": cmd,
        "val_start": val_start,
        "winner": winner["key"],
        "learned_is_winner": same,
        "missing": [k for k, _ in missing],
        "rows": [
            {
                "label": r["label"],
                "heldout_nll": r["nll"],
                "rule2_score": r["rule2"],
                "best_loss": r["cand"]["best_loss"] if r["kind"] == "candidate" else None,
                **{k: r["summary"].get(k) for k in keep},
            }
            for r in rows
        ],
        "learned": {k: s_l.get(k) for k in keep},
        "learned_calibration": s_l.get("calibration"),
        "noassoc": [
            {"mode": n["mode"], **({"error": n["error"]} if "error" in n else {k: n["summary"].get(k) for k in keep})}
            for n in noassoc
        ],
    }
    write_report(args.out, lines, data)
    print(f"[vp] wrote {args.out}, {Path(args.out).with_suffix('.png')}")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())

"""Issue 25 §3: the UTIAS models on every MRCLAM robot we have, before and after ``dslam calibrate``.

    DSLAM_DATA=../shared/datasets python scripts/studies/utias_generalise.py [--work /tmp/utias_generalise]
        [--only plain,committed,calibrated] [--robots SPEC ...] [--summarise-only]

Methods: ``plain`` = ``dslam run configs/utias.yaml`` (hand-tuned), ``committed`` = ``dslam eval`` of
``results/utias_learned/checkpoint.eqx`` with ``configs/utias_learned.yaml``, ``calibrated`` = ``dslam
calibrate`` of that checkpoint on the robot's own log (no truth read) then ``dslam eval`` of the result.
Every run's summary is kept under ``WORK/<method>/<robot>/`` (reused when present, so two processes can
split the robots). Writes ``results/utias_generalise.md`` and ``results/utias_generalise.json``.

The split (docs/calibration.md, written before the test numbers were seen): Dataset1 robots 1-3 train
the committed model, Dataset1 robot 4 selects (the model and every calibration design choice), every
other robot is a test run. Datasets 3 and 4 have no robot truth: map RMSE only (the map moved onto the
landmark truth by SE(2) on the landmark ids, as ``dslam eval`` reports it there).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

ROBOTS = (
    [f"utias/MRCLAM_Dataset1/Robot{r}" for r in range(1, 6)]
    + [f"utias/MRCLAM_Dataset6/Robot{r}" for r in range(1, 6)]
    + [f"utias/MRCLAM_Dataset7/Robot{r}" for r in range(1, 6)]
    + [f"utias/MRCLAM_Dataset3/Robot{r}" for r in (1, 2, 3, 5)]
    + [f"utias/MRCLAM_Dataset4/Robot{r}" for r in range(1, 6)]
)
ROLE = {
    "utias/MRCLAM_Dataset1/Robot1": "train",
    "utias/MRCLAM_Dataset1/Robot2": "train",
    "utias/MRCLAM_Dataset1/Robot3": "train",
    "utias/MRCLAM_Dataset1/Robot4": "selection",
}
METHODS = ("plain", "committed", "calibrated")
LABEL = {
    "plain": "hand-tuned configs/utias.yaml",
    "committed": "committed model",
    "calibrated": "committed model after dslam calibrate",
}
KEYS = (
    "ate_rmse_m",
    "ate_aligned_rmse_m",
    "landmark_rmse_m",
    "nees_mean",
    "nees_inside",
    "recoveries",
    "obs_rejected",
    "obs_update",
)
TARGETS = {"mean ATE <= 0.40 m": 0.40, "mean aligned ATE <= 0.15 m": 0.15, "max aligned ATE <= 0.6 m": 0.6}
PLAIN, LEARNED, CKPT = "configs/utias.yaml", "configs/utias_learned.yaml", "results/utias_learned/checkpoint.eqx"


def _safe(spec: str) -> str:
    return spec.replace("utias/MRCLAM_", "").replace("/", "_")


def run_one(method: str, spec: str, work: Path, log, reuse: Path = None, reuse_recover: Path = None) -> dict:
    from dslam.config import load_config
    from dslam.io import write_json

    d = work / method / _safe(spec)
    path = d / "result.json"
    if path.exists():
        return json.loads(path.read_text())
    extra = {}
    if method == "plain":
        from dslam.experiments.run import run_config

        s = run_config(load_config(PLAIN, ["output.plots=false"]), out_dir=d / "run", spec=spec, log=lambda m: None)
    elif method == "committed" and reuse_recover is not None and (reuse_recover / _safe(spec) / "result.json").exists():
        # an earlier run of this script's former `recover` method: the committed model with
        # recover.enable=true, which is what the shipped config runs now
        s = json.loads((reuse_recover / _safe(spec) / "result.json").read_text())
        extra = {"from": str(reuse_recover / _safe(spec))}
    elif method == "committed":
        from dslam.learn.train import evaluate

        s = evaluate(
            load_config(LEARNED, ["output.plots=false"]), CKPT, spec=spec, out_dir=d / "eval", log=lambda m: None
        )
    elif reuse is not None and (reuse / f"{_safe(spec)}_ref.json").exists():
        # the calibration check's unmodified case is this very run (same config, checkpoint and log)
        r = json.loads((reuse / f"{_safe(spec)}_ref.json").read_text())
        ev = json.loads((reuse / f"{_safe(spec)}_ref" / "eval" / "summary.json").read_text())
        cal = json.loads((reuse / f"{_safe(spec)}_ref" / "calibration.json").read_text())
        s = ev
        extra = {
            "gain_multiplier": cal["gain_multiplier"],
            "odom_shift_s": r["odom_shift_s"],
            "calibrate_runtime_s": cal["runtime_s"],
            "from": str(reuse),
        }
    else:
        from dslam.learn.calibrate import calibrate
        from dslam.learn.train import evaluate

        cfg = load_config(LEARNED, [])
        rep = calibrate(cfg, CKPT, spec=spec, out_dir=d / "calibrate", log=log)
        s = evaluate(
            load_config(LEARNED, ["output.plots=false"]),
            d / "calibrate" / "checkpoint.eqx",
            spec=spec,
            out_dir=d / "eval",
            log=lambda m: None,
        )
        extra = {
            "gain_multiplier": rep["gain_multiplier"],
            "odom_shift_s": rep["odom_shift_s"],
            "calibrate_runtime_s": rep["runtime_s"],
        }
    res = {k: s.get(k) for k in KEYS}
    res.update(
        extra, robot=spec, method=method, role=ROLE.get(spec, "test"), has_robot_truth=s.get("ate_rmse_m") is not None
    )
    write_json(path, res)
    log(
        f"[generalise] {method} {spec}: ATE {res['ate_rmse_m']}, aligned {res['ate_aligned_rmse_m']}, "
        f"map {res['landmark_rmse_m']}"
    )
    return res


def _f(v, fmt="{:.3f}"):
    return "–" if v is None else (("yes" if v else "no") if isinstance(v, bool) else fmt.format(v))


def report(work: Path, out_md: Path, out_json: Path) -> dict:
    from dslam.io import write_json, write_text

    rows = {}
    for m in METHODS:
        for spec in ROBOTS:
            p = work / m / _safe(spec) / "result.json"
            if p.exists():
                rows[(m, spec)] = json.loads(p.read_text())
    recov_available = any(r.get("recoveries") is not None for r in rows.values())
    summary = {}
    for m in METHODS:
        test = [
            rows[(m, s)]
            for s in ROBOTS
            if (m, s) in rows and ROLE.get(s, "test") == "test" and rows[(m, s)]["has_robot_truth"]
        ]
        planned = [s for s in ROBOTS if ROLE.get(s, "test") == "test" and "Dataset3" not in s and "Dataset4" not in s]
        if not test:
            summary[m] = {"runs": 0, "planned": len(planned)}
            continue
        ate = [r["ate_rmse_m"] for r in test]
        al = [r["ate_aligned_rmse_m"] for r in test]
        ins = [bool(r["nees_inside"]) for r in test]
        summary[m] = {
            "runs": len(test),
            "planned": len(planned),
            "mean_ate_m": sum(ate) / len(ate),
            "mean_aligned_ate_m": sum(al) / len(al),
            "max_aligned_ate_m": max(al),
            "nees_inside_runs": sum(ins),
            "targets": {
                "mean ATE <= 0.40 m": sum(ate) / len(ate) <= 0.40,
                "mean aligned ATE <= 0.15 m": sum(al) / len(al) <= 0.15,
                "no aligned ATE above 0.6 m": max(al) <= 0.6,
                "NEES inside its 95 % bounds on most runs": sum(ins) > len(ins) / 2,
                "all test runs present": len(test) == len(planned),
            },
        }
    lines = [
        "# UTIAS MRCLAM: generalisation to unseen robots and datasets, before and after `dslam calibrate`",
        "",
        "Command: `DSLAM_DATA=../shared/datasets python scripts/studies/utias_generalise.py` (runs kept under its "
        "`--work` folder; `--reuse-check W` takes the unmodified (`ref`) calibrations of "
        "scripts/studies/utias_calibrate_check.py as the calibrated runs of those robots, `--reuse-recover DIR` the "
        "rows of an earlier run with recover.enable=true as the committed runs). Split fixed before the test numbers were looked at (docs/calibration.md): Dataset1 "
        "robots 1-3 train the committed model, Dataset1 robot 4 selects (the model, and every design choice of "
        "`dslam calibrate`), all other robots are test runs. Datasets 3 and 4 have no robot truth: map RMSE "
        "only (the map moved onto the landmark truth by SE(2) on the landmark ids). "
        "`calibrated` = `dslam calibrate --config configs/utias_learned.yaml --checkpoint "
        "results/utias_learned/checkpoint.eqx --data SPEC --out DIR` (no truth file read) then `dslam eval "
        "--config configs/utias_learned.yaml --checkpoint DIR/checkpoint.eqx --data SPEC`.",
        "",
        "Recoveries: summary.json `recoveries`. The divergence recovery of issue 25 §2 is on in the shipped "
        "configs (`recover.enable: true` in configs/utias.yaml, inherited by configs/utias_learned.yaml), so every "
        "method here runs with it. `calibrated` uses `dslam calibrate` as shipped (docs/calibration.md: command "
        "scale and shift found by a profile and pattern search of the robust innovation score, no truth read)."
        + ("" if recov_available else " No run with it was made yet."),
        "",
        "## Targets (issue 25 §3), test runs with robot truth (Dataset1 robot 5, Datasets 6 and 7)",
        "",
        "| method | runs | mean ATE [m] (<= 0.40) | mean aligned ATE [m] (<= 0.15) | max aligned ATE [m] (<= 0.6) | "
        "NEES inside bounds (most runs) | targets met |",
        "|---|---|---|---|---|---|---|",
    ]
    for m in METHODS:
        s = summary[m]
        if not s["runs"]:
            lines.append(f"| {LABEL[m]} | 0 of {s['planned']} | – | – | – | – | not run |")
            continue
        met = [k for k, v in s["targets"].items() if v]
        lines.append(
            f"| {LABEL[m]} | {s['runs']} of {s['planned']} | {s['mean_ate_m']:.3f} | {s['mean_aligned_ate_m']:.3f} | "
            f"{s['max_aligned_ate_m']:.3f} | {s['nees_inside_runs']} of {s['runs']} | "
            f"{len(met)} of {len(s['targets'])}: "
            + "; ".join(f"{k}: {'met' if v else 'NOT met'}" for k, v in s["targets"].items())
            + " |"
        )
    lines += [
        "",
        "## Every robot",
        "",
        "| robot | role | method | ATE [m] | aligned ATE [m] | map RMSE [m] | NEES mean | NEES inside | "
        "recoveries | rejected / updates | calibration (gain v, omega; shift) |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for spec in ROBOTS:
        for m in METHODS:
            r = rows.get((m, spec))
            if r is None:
                lines.append(f"| {spec} | {ROLE.get(spec, 'test')} | {m} | not run | | | | | | | |")
                continue
            cal = (
                (f"x{r['gain_multiplier']['v']:.3f}, x{r['gain_multiplier']['omega']:.3f}; {r['odom_shift_s']:+.2f} s")
                if m == "calibrated"
                else ""
            )
            lines.append(
                f"| {spec} | {r['role']} | {m} | {_f(r['ate_rmse_m'])} | {_f(r['ate_aligned_rmse_m'])} | "
                f"{_f(r['landmark_rmse_m'])} | {_f(r['nees_mean'], '{:.2f}')} | {_f(r['nees_inside'])} | "
                f"{_f(r['recoveries'], '{:d}')} | {r['obs_rejected']} / {r['obs_update']} | {cal} |"
            )
    doc = {
        "summary": summary,
        "rows": [dict(v) for v in rows.values()],
        "split": ROLE,
        "recoveries_available": recov_available,
    }
    write_text(out_md, "\n".join(lines) + "\n")
    write_json(out_json, doc)
    return doc


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--work", default="/tmp/utias_generalise")
    ap.add_argument("--only", default=",".join(METHODS))
    ap.add_argument("--robots", nargs="*", default=list(ROBOTS))
    ap.add_argument("--out", default="results/utias_generalise.md")
    ap.add_argument("--summarise-only", action="store_true")
    ap.add_argument(
        "--reuse-check",
        default=None,
        metavar="DIR",
        help="the work folder of scripts/studies/utias_calibrate_check.py: its unmodified ('ref') calibrations "
        "are the calibrated runs of those robots",
    )
    ap.add_argument(
        "--reuse-recover",
        default=None,
        metavar="DIR",
        help="WORK/recover of an earlier run of this script (committed model with recover.enable=true, what "
        "the shipped config runs now): its results are the committed runs of those robots",
    )
    args = ap.parse_args(argv)
    work = Path(args.work)
    reuse_recover = None if args.reuse_recover is None else Path(args.reuse_recover)
    reuse = None if args.reuse_check is None else Path(args.reuse_check)
    if not args.summarise_only:
        from dslam.experiments.run import enable_x64_if_needed

        enable_x64_if_needed(None)
        for m in args.only.split(","):
            for spec in args.robots:
                try:
                    run_one(m, spec, work, log=lambda s: print(s, flush=True), reuse=reuse, reuse_recover=reuse_recover)
                except Exception as e:  # noqa: BLE001  (a failing run is reported, the others go on)
                    print(f"[generalise] {m} {spec}: FAILED: {type(e).__name__}: {e}", flush=True)
    out = Path(args.out)
    report(work, out, out.with_suffix(".json"))
    print(out.read_text())
    return 0


if __name__ == "__main__":
    sys.exit(main())

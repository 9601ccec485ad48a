"""The calibration check of issue 25 §1 (docs/calibration.md, fixed before it was run).

    DSLAM_DATA=../shared/datasets python scripts/studies/utias_calibrate_check.py [--robots utias/MRCLAM_Dataset1/Robot5 ...]
        [--cases ref,v0.6,...] [--work /tmp/calib_check] [--out results/utias_calibrate_check.json]

For each robot: ``dslam eval`` of the committed model on the unmodified log (the baseline ATE);
then for each case (recorded commands scaled by ``kv``, ``kw`` and moved ``s`` seconds later
with ``data.odom_scale`` / ``data.odom_shift_s``): ``dslam calibrate`` (truth files hidden) from
the committed checkpoint, and ``dslam eval`` of the calibrated checkpoint on the same modified
log. Each case's result is kept in ``WORK/<robot>_<case>.json`` (an existing one is reused, so
two processes can share the robots and a stopped run resumes); ``--out`` gets every result
found and the pass rule's verdict, and the same as a table next to it (``.md``);
``--summarise-only`` writes them without running anything. The compiled filters are kept in a
persistent JAX cache (``--jax-cache``): the cases of one robot have the same shapes, so only the
first one compiles (``calibrate_wall_s`` of the others is mostly the search itself).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROBOTS = ("utias/MRCLAM_Dataset1/Robot5", "utias/MRCLAM_Dataset6/Robot1", "utias/MRCLAM_Dataset7/Robot3")
#: name -> (kv, kw, shift s [s]), as fixed in docs/calibration.md
CASES = {
    "ref": (1.0, 1.0, 0.0),
    "v0.6": (0.6, 1.0, 0.0),
    "v1.4": (1.4, 1.0, 0.0),
    "w0.6": (1.0, 0.6, 0.0),
    "w1.4": (1.0, 1.4, 0.0),
    "late0.5": (1.0, 1.0, 0.5),
    "early0.5": (1.0, 1.0, -0.5),
    "mixA": (0.6, 1.4, 0.5),
    "mixB": (1.4, 0.6, -0.5),
}
GAIN_TOL = 0.05
SHIFT_TOL_S = 0.1
ATE_FACTOR = 1.25
CONFIG = "configs/utias_learned.yaml"
CHECKPOINT = "results/utias_learned/checkpoint.eqx"


def _safe(spec: str) -> str:
    return spec.replace("utias/MRCLAM_", "").replace("/", "_")


def overrides(case: str) -> list:
    kv, kw, s = CASES[case]
    return [f"data.odom_scale=[{kv},{kw}]", f"data.odom_shift_s={s}", "output.plots=false"]


def run_case(spec: str, case: str, work: Path, log) -> dict:
    from dslam.config import load_config
    from dslam.learn.calibrate import calibrate
    from dslam.learn.train import evaluate

    path = work / f"{_safe(spec)}_{case}.json"
    if path.exists():
        return json.loads(path.read_text())
    cfg = load_config(CONFIG, overrides(case))
    out = work / f"{_safe(spec)}_{case}"
    t0 = time.perf_counter()
    rep = calibrate(cfg, CHECKPOINT, spec=spec, out_dir=out, log=log)
    wall = time.perf_counter() - t0
    ev = evaluate(cfg, out / "checkpoint.eqx", spec=spec, out_dir=out / "eval", log=lambda m: None)
    res = {
        "robot": spec,
        "case": case,
        "kv": CASES[case][0],
        "kw": CASES[case][1],
        "shift_s": CASES[case][2],
        "gain_v": rep["after"]["motion"]["v"]["gain"],
        "gain_omega": rep["after"]["motion"]["omega"]["gain"],
        "odom_shift_s": rep["odom_shift_s"],
        "odom_scale": rep.get("odom_scale"),
        "lag_tau_s": rep["after"]["lag_tau_s"],
        "score_before": rep["before"]["score"],
        "score_after": rep["after"]["score"],
        "calibrate_wall_s": wall,
        "ate_rmse_m": ev["ate_rmse_m"],
        "ate_aligned_rmse_m": ev["ate_aligned_rmse_m"],
        "landmark_rmse_m": ev["landmark_rmse_m"],
        "nees_mean": ev["nees_mean"],
    }
    from dslam.io import write_json

    write_json(path, res)
    log(
        f"[check] {spec} {case}: gains {res['gain_v']:.3f} / {res['gain_omega']:.3f}, shift {res['odom_shift_s']:+.2f} s, "
        f"ATE {res['ate_rmse_m']:.3f} m ({wall:.0f} s)"
    )
    return res


def baseline(spec: str, work: Path) -> dict:
    from dslam.config import load_config
    from dslam.learn.train import evaluate

    path = work / f"{_safe(spec)}_baseline.json"
    if path.exists():
        return json.loads(path.read_text())
    cfg = load_config(CONFIG, ["output.plots=false"])
    ev = evaluate(cfg, CHECKPOINT, spec=spec, out_dir=work / f"{_safe(spec)}_baseline", log=lambda m: None)
    res = {"robot": spec, "ate_rmse_m": ev["ate_rmse_m"], "ate_aligned_rmse_m": ev["ate_aligned_rmse_m"]}
    from dslam.io import write_json

    write_json(path, res)
    return res


def verdict(results: list, baselines: dict) -> list:
    """Each modified run with its three checks (docs/calibration.md); runs without their ref are unjudged."""
    ref = {r["robot"]: r for r in results if r["case"] == "ref"}
    rows = []
    for r in results:
        if r["case"] == "ref":
            continue
        row = dict(r)
        b, f = baselines.get(r["robot"]), ref.get(r["robot"])
        if f is None or b is None:
            row["pass"] = None
            rows.append(row)
            continue
        row["gain_v_err"] = r["kv"] * r["gain_v"] / f["gain_v"] - 1.0
        row["gain_omega_err"] = r["kw"] * r["gain_omega"] / f["gain_omega"] - 1.0
        row["shift_err_s"] = r["odom_shift_s"] - f["odom_shift_s"] + r["shift_s"]
        row["ate_ratio"] = r["ate_rmse_m"] / b["ate_rmse_m"]
        row["ate_ratio_to_ref"] = r["ate_rmse_m"] / f["ate_rmse_m"]  # shown, not part of the rule
        row["pass_gain"] = abs(row["gain_v_err"]) <= GAIN_TOL and abs(row["gain_omega_err"]) <= GAIN_TOL
        row["pass_shift"] = abs(row["shift_err_s"]) <= SHIFT_TOL_S + 1e-9
        row["pass_ate"] = row["ate_ratio"] <= ATE_FACTOR
        row["pass"] = row["pass_gain"] and row["pass_shift"] and row["pass_ate"]
        rows.append(row)
    return rows


def summarise(work: Path, out: Path) -> dict:
    from dslam.io import write_json

    results = [json.loads(p.read_text()) for p in sorted(work.glob("*.json")) if not p.name.endswith("_baseline.json")]
    baselines = {json.loads(p.read_text())["robot"]: json.loads(p.read_text()) for p in work.glob("*_baseline.json")}
    rows = verdict(results, baselines)
    judged = [r for r in rows if r["pass"] is not None]
    doc = {
        "protocol": "docs/calibration.md",
        "config": CONFIG,
        "checkpoint": CHECKPOINT,
        "gain_tol": GAIN_TOL,
        "shift_tol_s": SHIFT_TOL_S,
        "ate_factor": ATE_FACTOR,
        "baselines": baselines,
        "refs": [r for r in results if r["case"] == "ref"],
        "runs": rows,
        "runs_planned": len(ROBOTS) * (len(CASES) - 1),
        "runs_judged": len(judged),
        "runs_passed": sum(bool(r["pass"]) for r in judged),
        "all_pass": bool(judged) and all(r["pass"] for r in judged) and len(judged) == len(ROBOTS) * (len(CASES) - 1),
    }
    write_json(out, doc)
    write_table(doc, out.with_suffix(".md"))
    return doc


def write_table(doc: dict, path: Path) -> None:
    """The verdict as a markdown table (the rule stated, pass or fail per run)."""
    from dslam.io import write_text

    lines = [
        "# `dslam calibrate` check on modified logs (issue 25 §1; protocol: docs/calibration.md)",
        "",
        "Command: `DSLAM_DATA=../shared/datasets taskset -c 1 python scripts/studies/utias_calibrate_check.py "
        "--work W` (resumable). Each modified log (recorded commands scaled by kv, kw and moved s later) is "
        f"calibrated from `{doc['checkpoint']}` with `{doc['config']}`, no truth file on disk, then evaluated.",
        "",
        "Rule, per modified run, against the same robot's calibration of its unmodified log (`ref`) and the "
        f"committed model's ATE on the unmodified log (baseline): (1) gains within {100 * doc['gain_tol']:.0f} %: "
        "|kv g_v / g_v,ref - 1| and |kw g_w / g_w,ref - 1| (g = the calibrated effective gain on the recorded "
        f"commands); (2) shift: |d - d_ref + s| <= {doc['shift_tol_s']} s; (3) ATE after calibration <= "
        f"{doc['ate_factor']} x baseline. A run passes when all three hold.",
        "",
        f"**Outcome: {doc['runs_passed']} of {doc['runs_judged']} judged runs pass ({doc['runs_planned']} planned); "
        f"check {'PASSED' if doc['all_pass'] else 'NOT passed'}.**",
        "",
        "Per criterion, of the judged runs: "
        + ", ".join(
            f"{name} {sum(bool(r[k]) for r in doc['runs'] if r['pass'] is not None)}"
            for name, k in (("gains", "pass_gain"), ("shift", "pass_shift"), ("ATE", "pass_ate"))
        )
        + f" of {doc['runs_judged']} pass.",
        "",
        "| robot | baseline ATE [m] | ref: g_v, g_w, shift [s] | ref ATE [m] |",
        "|---|---|---|---|",
    ]
    for f in doc["refs"]:
        b = doc["baselines"].get(f["robot"], {})
        lines.append(
            f"| {f['robot']} | {b.get('ate_rmse_m', float('nan')):.3f} | {f['gain_v']:.4f}, {f['gain_omega']:.4f}, "
            f"{f['odom_shift_s']:+.2f} | {f['ate_rmse_m']:.3f} |"
        )
    lines += [
        "",
        "| robot | case (kv, kw, s) | gain err v | gain err omega | shift err [s] | ATE after [m] | x baseline | "
        "x ref's ATE (not in the rule) | calibrate [s] | verdict |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in doc["runs"]:
        head = f"| {r['robot']} | {r['case']} ({r['kv']}, {r['kw']}, {r['shift_s']:+.1f}) |"
        if r["pass"] is None:
            lines.append(head + " – | – | – | – | – | – | – | not judged (no ref / baseline) |")
            continue
        why = [k for k, ok in (("gain", r["pass_gain"]), ("shift", r["pass_shift"]), ("ATE", r["pass_ate"])) if not ok]
        lines.append(
            head + f" {100 * r['gain_v_err']:+.1f} % | {100 * r['gain_omega_err']:+.1f} % | {r['shift_err_s']:+.2f} | "
            f"{r['ate_rmse_m']:.3f} | {r['ate_ratio']:.2f} | {r['ate_ratio_to_ref']:.2f} | {r['calibrate_wall_s']:.0f} | "
            + ("PASS" if r["pass"] else "FAIL (" + ", ".join(why) + ")")
            + " |"
        )
    write_text(path, "\n".join(lines) + "\n")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--robots", nargs="*", default=list(ROBOTS))
    ap.add_argument("--cases", default=",".join(CASES))
    ap.add_argument("--work", default="/tmp/calib_check")
    ap.add_argument("--out", default="results/utias_calibrate_check.json")
    ap.add_argument("--summarise-only", action="store_true")
    ap.add_argument("--jax-cache", default="/tmp/calib_check_jax_cache", help="persistent compilation cache")
    args = ap.parse_args(argv)
    work = Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    if not args.summarise_only:
        import jax

        from dslam.experiments.run import enable_x64_if_needed

        jax.config.update("jax_compilation_cache_dir", args.jax_cache)
        enable_x64_if_needed(None)
        for spec in args.robots:
            baseline(spec, work)
        for case in args.cases.split(","):  # every robot's case before the next case
            for spec in args.robots:
                run_case(spec, case, work, log=lambda m: print(m, flush=True))
    doc = summarise(work, Path(args.out))
    for r in doc["runs"]:
        if r["pass"] is None:
            print(f"{r['robot']} {r['case']}: no ref / baseline yet")
            continue
        print(
            f"{r['robot']:32s} {r['case']:9s} gain err v {100 * r['gain_v_err']:+6.1f} % w {100 * r['gain_omega_err']:+6.1f} %"
            f"  shift err {r['shift_err_s']:+.2f} s  ATE {r['ate_rmse_m']:.3f} m (x{r['ate_ratio']:.2f})"
            f"  {'PASS' if r['pass'] else 'FAIL'}"
        )
    print(f"passed {doc['runs_passed']} of {doc['runs_judged']} judged ({doc['runs_planned']} planned)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

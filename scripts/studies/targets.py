"""Issue 4's targets, each against the committed result that answers it: one table, nothing re-run.

    python scripts/studies/targets.py [--results results] [--out results/studies/targets/targets.md]

Reads only committed files: the ``summary.json`` of each committed model's evaluation, the
car-park replicate and map-protocol reports, the hand-tuned UTIAS baseline
(``utias_baseline.json``), the simulator run's learned correction and the random-draw study.
Every row says the number, the target, met or not, and the command that produced the number.
A missing file is an error naming the command that writes it. Writes ``--out`` and ``<out>.json``.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

EVAL_CP = "dslam eval --config configs/carpark_learned.yaml --checkpoint results/carpark_learned/checkpoint.eqx --data carpark"
EVAL_MAP = "dslam eval --config configs/carpark_map.yaml --checkpoint results/carpark_map/checkpoint.eqx --data carpark"
EVAL_R5 = (
    "dslam eval --config configs/utias_learned.yaml --checkpoint results/utias_learned/checkpoint.eqx "
    "--data utias/MRCLAM_Dataset1/Robot5"
)
#: file (relative to --results) -> the command that writes it
SOURCES = {
    "carpark_learned/eval_carpark/summary.json": EVAL_CP,
    "carpark_map/eval_carpark/summary.json": EVAL_MAP,
    "studies/carpark_replicate/carpark_replicate.json": "python scripts/studies/carpark_replicate.py",
    "studies/carpark_map/carpark_map.json": "python scripts/studies/carpark_map.py",
    "utias_learned/eval_utias_MRCLAM_Dataset1_Robot5/summary.json": EVAL_R5,
    "studies/utias_baseline/utias_baseline.json": "python scripts/studies/utias_baseline.py",
    "sim_learn/train_summary.json": "dslam train configs/sim_learn.yaml",
    "studies/sim_recovery/sim_recovery.json": "python scripts/studies/sim_recovery.py --config configs/sim_learn.yaml --draws 8 --rng-seed 1",
}


def load(results: Path) -> dict:
    """Every source file, parsed; SystemExit naming the command for a missing one."""
    out = {}
    for rel, cmd in SOURCES.items():
        p = results / rel
        if not p.is_file():
            raise SystemExit(f"targets: {p} not found; it is written by `{cmd}`")
        out[rel] = json.loads(p.read_text())
    return out


#: the issue's targets: (name, how many of the rows below are its parts, "any" or "all" of them)
TARGETS = (
    ("car-park map (either protocol)", 2, "any"),
    ("car-park held-out ATE", 1, "all"),
    ("UTIAS robot-5 ATE: unaligned, aligned and against the hand-tuned run", 3, "all"),
    ("held-out pose NEES (car park and UTIAS robot 5)", 2, "all"),
    ("simulator bias recovery", 1, "all"),
)


def targets(rs: list[dict]) -> list[dict]:
    """The rows grouped into the issue's targets (:data:`TARGETS`, in order):
    ``{"target", "parts", "met", "procedure"}``, met = any / all of its parts; ``procedure``: a met
    part's ``{"met", "of"}`` groups of seeds when its procedure meets it in at most half of them."""
    if sum(n for _, n, _ in TARGETS) != len(rs):
        raise ValueError(f"{len(rs)} rows for {sum(n for _, n, _ in TARGETS)} target parts")
    out, i = [], 0
    for name, n, how in TARGETS:
        parts = rs[i : i + n]
        met = (any if how == "any" else all)(r["met"] for r in parts)
        # a part met by its committed run whose procedure (the same selection repeated on other
        # seeds) mostly does not meet it: the headline says so
        weak = [
            r["procedure"]
            for r in parts
            if r["met"] and r.get("procedure") and r["procedure"]["met"] * 2 <= r["procedure"]["of"]
        ]
        out.append(
            {
                "target": name,
                "parts": [r["target"] for r in parts],
                "met": bool(met),
                "procedure": weak[0] if met and weak else None,
            }
        )
        i += n
    return out


def _seed_span(seeds: list) -> str:
    """'0-8' for consecutive seeds, else '0, 2, 5'."""
    if seeds and seeds == list(range(seeds[0], seeds[0] + len(seeds))) and len(seeds) > 2:
        return f"{seeds[0]}-{seeds[-1]}"
    return ", ".join(str(x) for x in seeds)


def _fused(groups: list) -> str:
    """'; N seeds' maps fused (...): a/b/c m, k of n groups meet it' for the seed ensembles' test
    groups (``{"seeds", "landmark_rmse_m", "met"}`` each), '' for none."""
    if not groups:
        return ""
    return (
        f"; {len(groups[0]['seeds'])} seeds' maps fused (a procedure of its own, tested on seeds "
        f"{_seed_span(sorted(s for g in groups for s in g['seeds']))}; not this row's verdict): "
        + " / ".join(
            "none matched" if g["landmark_rmse_m"] is None else f"{g['landmark_rmse_m']:.3f} m" for g in groups
        )
        + f", {sum(g['met'] for g in groups)} of {len(groups)} groups meet it"
    )


def rows(d: dict) -> list[dict]:
    """The targets' parts as ``{"target", "reached", "met", "command"}`` rows (``met``: bool),
    in the order of :data:`TARGETS`."""
    cp = d["carpark_learned/eval_carpark/summary.json"]
    mp = d["carpark_map/eval_carpark/summary.json"]
    r5 = d["utias_learned/eval_utias_MRCLAM_Dataset1_Robot5/summary.json"]
    base5 = d["studies/utias_baseline/utias_baseline.json"]["robots"]["5"]
    kept = [g["kept"] for g in d["studies/carpark_replicate/carpark_replicate.json"]["variants"][0]["groups"]]
    mv = d["studies/carpark_map/carpark_map.json"]["verdict"]
    map_seeds = sorted(int(r["seed"]) for r in d["studies/carpark_map/carpark_map.json"]["runs"])

    def map_ok(s):  # every surveyed beacon matched, at most 4 other landmarks
        return (
            s["landmark_rmse_m"] <= 0.12
            and s["landmarks_matched"] == s["landmarks_true"]
            and s["landmarks_spurious"] <= 4
        )

    def pm(xs):
        return f"{np.mean(xs):.3f} ± {np.std(xs):.3f} m"

    cmap = d["studies/carpark_map/carpark_map.json"]
    # seeds run later: the GPS pick's test, then the seed ensembles' (their fused maps are a procedure of their own)
    more = (cmap.get("prospective_runs") or []) + (cmap.get("ensemble_runs") or [])
    later = (
        ""
        if not more
        else (
            f"; seeds {_seed_span(sorted(int(r['seed']) for r in more))}, run later: "
            + pm([r["landmark_rmse_m"] for r in more])
        )
    )
    later += _fused([g for g in (cmap.get("ensembles") or {}).get("prospective") or [] if not g["missing"]])
    split_fused = _fused(
        [
            {"seeds": f["seeds"], **f["fused"]}
            for f in d["studies/carpark_replicate/carpark_replicate.json"]["variants"][0].get("fused") or []
            if f["prospective"] and not f["missing"]
        ]
    )

    sim = d["sim_learn/train_summary.json"]["learned_best"]["motion"]
    bias, scale = sim["steer"]["equiv_bias"], sim["speed"]["equiv_scale_error"]
    sim_cfg = d["sim_learn/train_summary.json"]["config"]["sim"]  # what the run injected
    inj_bias, inj_scale = sim_cfg["steer_bias_deg"], sim_cfg["speed_scale_error"]
    bias_err = abs(bias - inj_bias) / abs(inj_bias)
    scale_err = abs(scale - inj_scale) / abs(inj_scale)
    draws = d["studies/sim_recovery/sim_recovery.json"]
    n_in = sum(r["bias_rel_err"] <= 0.1 and r["scale_rel_err"] <= 0.1 for r in draws)
    below = 1.0 - r5["ate_rmse_m"] / base5["ate_rmse_m"]

    def nees(s, part="", also=""):
        """'<mean> in|outside [lo, hi] (...)', the word from the summary's own ``nees<part>_inside``.
        The bounds are one step's 95 % chi-square interval applied to the run's mean (the issue's
        reading); a mean under half or over twice the dof is said to be conservative / overconfident."""
        m, dof = s[f"nees{part}_mean"], s["nees_dof"]
        lean = (
            "; under half of that: conservative (covariance larger than the errors)"
            if m < 0.5 * dof
            else "; over twice that: overconfident"
            if m > 2 * dof
            else ""
        )
        return (
            f"{m:.2f} {'in' if s[f'nees{part}_inside'] else 'outside'} "
            f"[{s['nees_lo']:.2f}, {s['nees_hi']:.2f}] (one step's bounds on the mean; a consistent filter: "
            f"{dof}{also}{lean})"
        )

    return [
        {
            "target": "car-park map <= 0.12 m, 15/15 matched, <= 4 spurious (split protocol)",
            "reached": f"{cp['landmark_rmse_m']:.3f} m, {cp['landmarks_matched']}/{cp['landmarks_true']}, "
            f"{cp['landmarks_spurious']} spurious; the procedure over {len(kept)} groups of seeds: "
            f"{pm([k['landmark_rmse_m'] for k in kept])}" + split_fused,
            "met": map_ok(cp),
            "command": EVAL_CP,
            "procedure": {"met": sum(map_ok(dict(cp, **k)) for k in kept), "of": len(kept)},
        },
        {
            "target": "car-park map <= 0.12 m, 15/15, <= 4 spurious (map protocol: whole log's GPS)",
            "reached": f"{mp['landmark_rmse_m']:.3f} m, {mp['landmarks_matched']}/{mp['landmarks_true']}, "
            f"{mp['landmarks_spurious']} spurious; seeds {_seed_span(map_seeds)}: "
            f"{mv['mean_map_m']:.3f} ± {mv['std_map_m']:.3f} m" + later,
            "met": map_ok(mp),
            "command": EVAL_MAP,
        },
        {
            "target": "car-park ATE <= 0.15 m on the held-out last 30 %",
            "reached": f"{cp['ate_last30_rmse_m']:.3f} m; the procedure: {pm([k['ate_last30_rmse_m'] for k in kept])} "
            f"({sum(k['ate_last30_rmse_m'] <= 0.15 for k in kept)} of {len(kept)} groups)",
            "met": cp["ate_last30_rmse_m"] <= 0.15,
            "command": EVAL_CP,
            "procedure": {"met": sum(k["ate_last30_rmse_m"] <= 0.15 for k in kept), "of": len(kept)},
        },
        {
            "target": "UTIAS robot-5 ATE <= 0.50 m, unaligned",
            "reached": f"{r5['ate_rmse_m']:.3f} m",
            "met": r5["ate_rmse_m"] <= R5_ATE_M,
            "command": EVAL_R5,
        },
        {
            "target": "UTIAS robot-5 ATE <= 0.22 m, SE(2)-aligned",
            "reached": f"{r5['ate_aligned_rmse_m']:.3f} m",
            "met": r5["ate_aligned_rmse_m"] <= 0.22,
            "command": EVAL_R5,
        },
        {
            "target": ">= 25 % below the hand-tuned configs/utias.yaml (robot 5, ATE)",
            "reached": f"{-100 * below:+.0f} % ({r5['ate_rmse_m']:.3f} against {base5['ate_rmse_m']:.3f} m; aligned "
            f"{100 * (r5['ate_aligned_rmse_m'] / base5['ate_aligned_rmse_m'] - 1):+.0f} %)",
            "met": below >= 0.25,
            "command": EVAL_R5 + "; python scripts/studies/utias_baseline.py",
        },
        {
            "target": "held-out pose NEES inside the 95 % bounds: car park, last 30 %",
            "reached": nees(cp, "_last30", f"; whole log {cp['nees_mean']:.2f}"),
            "met": bool(cp["nees_last30_inside"]),
            "command": EVAL_CP,
        },
        {
            "target": "held-out pose NEES inside the 95 % bounds: UTIAS robot 5 (the whole run)",
            "reached": nees(r5),
            "met": bool(r5["nees_inside"]),
            "command": EVAL_R5,
        },
        {
            "target": f"simulator: injected {inj_bias:+g}° steering bias / {100 * inj_scale:+g} % speed scale "
            "recovered within 10 %",
            "reached": f"{bias:+.3f}° / {100 * scale:+.3f} % (errors {100 * bias_err:.1f} % / {100 * scale_err:.1f} %); "
            f"random draws: {n_in}/{len(draws)} within 10 %",
            "met": bias_err <= 0.1 and scale_err <= 0.1 and len(draws) > 0 and n_in == len(draws),
            "command": "dslam train configs/sim_learn.yaml; " + SOURCES["studies/sim_recovery/sim_recovery.json"],
        },
    ]


def _verdict(t: dict) -> str:
    """'met', 'NOT met', or 'met by the committed run only (...)' for a weak procedure."""
    if not t["met"]:
        return "NOT met"
    p = t.get("procedure")
    if p is None:
        return "met"
    return (
        f"met by the committed run; the procedure that chose it, over {p['of']} groups of seeds (its own "
        f"and {p['of'] - 1} repeats on other seeds), meets it in {p['met']} of {p['of']} groups"
    )


def _count(runs: dict) -> int:
    return sum(1 for v in runs.values() if v)


#: The UTIAS robot-5 unaligned ATE target [m].
R5_ATE_M = 0.50


def utias_note(sel: dict) -> str:
    """The line that reads the UTIAS rows with the selection (``results/studies/utias_select/utias_select.json``): how
    well robot 4 stands for robot 5, and each candidate that robot 4 did not choose but whose mean
    robot-5 ATE over its runs meets :data:`R5_ATE_M`; those are named as not counted, with their
    robot-5 NEES against its bounds. Missing numbers are skipped, not fatal."""
    from dslam.metrics import chi2_bounds

    lo, hi = chi2_bounds(3)

    def mean(runs, r, k):
        xs = [v[r][k] for v in runs.values() if v and v.get(r) and v[r].get(k) is not None]
        return sum(xs) / len(xs) if xs else None

    rho = sel.get("robot4_robot5_rank_correlation")
    out = [
        "Read the UTIAS rows with the selection (`results/studies/utias_select/utias_select.md`): robot 4 chooses, robot 5 only "
        "tests"
    ]
    if rho and rho.get("ate") is not None:
        out.append(
            f"; over {rho['candidates']} candidates the rank correlation of their robot-4 and robot-5 mean "
            f"ATE is {rho['ate']:+.2f}, so robot 4 is a weak stand-in for robot 5"
        )
    best = sel.get("selected")
    r4_best = (sel.get("score_robot4_mean_ate") or {}).get(best)
    missed = []
    for n, runs in (sel.get("runs") or {}).items():
        a5 = mean(runs, "r5", "ate_rmse_m") if runs else None
        if n != best and a5 is not None and a5 <= R5_ATE_M:
            a4, e5 = mean(runs, "r4", "ate_rmse_m"), mean(runs, "r5", "nees_mean")
            missed.append(
                f"{n} (robot 4 {'–' if a4 is None else f'{a4:.3f}'} m"
                + ("" if r4_best is None else f" against the selection's {r4_best:.3f} m")
                + f") reads robot 5 {a5:.3f} m"
                + (
                    ""
                    if e5 is None
                    else f" (NEES {e5:.1f}, {'inside' if lo <= e5 <= hi else 'outside'} [{lo:.2f}, {hi:.2f}])"
                )
                + f" over its {_count(runs)} seed{'' if _count(runs) == 1 else 's'}"
            )
    if missed:
        out.append(". Not chosen by robot 4, and not counted here: " + "; ".join(missed))
    return "".join(out) + "."


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--results", type=Path, default=Path("results"))
    ap.add_argument("--out", type=Path, default=Path("results/studies/targets/targets.md"))
    args = ap.parse_args(argv)
    from dslam.io import write_report

    rs = rows(load(args.results))
    ts = targets(rs)
    n, k = sum(t["met"] for t in ts), sum(r["met"] for r in rs)
    lines = [
        "# Issue 4: every target against its committed result",
        "",
        "Command: `python scripts/studies/targets.py`. Read from the committed files; nothing is re-run here.",
        "",
        f"**{n} of the issue's {len(ts)} targets met** ({k} of their {len(rs)} parts): "
        + "; ".join(f"{t['target']}: {_verdict(t)}" for t in ts)
        + ".",
        "",
        "| part | reached | met? | command |",
        "|---|---|---|---|",
    ]
    lines += [f"| {r['target']} | {r['reached']} | {'yes' if r['met'] else '**no**'} | `{r['command']}` |" for r in rs]
    lines += [
        "",
        "Read the car-park rows with README 'Results': the laser-latency grid of the car-park config was "
        "chosen after looking at the untrained filter's whole-log GPS ATE, held-out last 30 % included "
        "(`results/studies/carpark_latency_select/carpark_latency_scan.md`), so that part was not kept blind.",
    ]
    sel = args.results / "studies/utias_select/utias_select.json"
    note = utias_note(json.loads(sel.read_text())) if sel.is_file() else None
    lines += [] if note is None else ["", note]
    write_report(args.out, lines + [""], {"targets": ts, "rows": rs, "met": n, "of": len(ts), "utias_note": note})
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())

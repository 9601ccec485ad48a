"""UTIAS model selection on robot 4, test on robot 5, over several seeds.

    DSLAM_DATA=../shared/datasets python scripts/studies/utias_select.py [--seeds 0 1 2] [--jobs 2]
        [--candidates NAME ...] [--timeout 1200] [--out results/studies/utias_select]

Every candidate is ``configs/utias_learned.yaml`` plus a few ``--set`` overrides
(:data:`CANDIDATES`). Each (candidate, seed) is trained on Dataset1 robots 1-3 (robot 4
early-stops, as in the config) and evaluated on robot 4 and robot 5 with ``dslam eval``.
The candidate with the lowest mean robot-4 ATE is selected (the start candidates, HONEST_RULE,
and the challengers, CHALLENGERS, take part only through their own rules, fixed before they
ran), and within it the seed with the lowest robot-4 ATE; robot 5 plays no part in any choice. Robot 5 is reported for
every run, so the spread over seeds is visible next to the selected run.

Each run is a ``dslam`` subprocess pinned to its own CPU, under a timeout (long UTIAS
trainings have hung inside XLA; see the README) and re-run once if it fails or times out.
Finished runs (their ``eval5/summary.json`` exists) are not repeated, unless their
``config.yaml`` differs from the candidate's config (then they are run again). The report
covers every candidate with finished runs, not only the ``--candidates`` run this time; the
run folders are not committed, so in a fresh clone a candidate's runs come from the committed
``utias_select.json`` if the config it stored for that candidate is the one asked for now.
Writes ``results/studies/utias_select/utias_select/<candidate>/seed<S>/`` (run folder, ``eval4/``,
``eval5/``), ``results/studies/utias_select/utias_select.json`` and ``results/studies/utias_select/utias_select.md``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from dslam.experiments.studies import jobs as _jobs

CONFIG = "configs/utias_learned.yaml"
SELECT = "utias/MRCLAM_Dataset1/Robot4"
TEST = "utias/MRCLAM_Dataset1/Robot5"


def _overrides(
    nll=None,
    range_bearing=None,
    val_windows=False,
    fej=False,
    iterations=1,
    defer=False,
    hetero=False,
    iterate_when=None,
    ema=0.0,
    carry=False,
    clip=False,
    start=None,
    cam=0.0,
) -> list:
    """``--set`` overrides on top of CONFIG. The filter variant (``filter.fej``, deferral,
    ``net.hetero``, ``net.clip_inputs``) is always spelled out, so that a candidate does not change when CONFIG's
    own choice does (finished runs are reused only if their config is unchanged)."""
    ov = [] if range_bearing is None else [f"net.range_bearing={range_bearing}"]
    ov += [] if nll is None else [f"loss.nll={nll}"]
    ov += [f"filter.fej={str(fej).lower()}"] + ([f"filter.iterations={iterations}"] if iterations > 1 else [])
    ov += [] if iterate_when is None else [f"filter.iterate_when={iterate_when}"]
    ov += ["train.val_windows=true"] if val_windows else []
    ov += ["assoc.defer_new=1.0" if defer else "assoc.defer_new=null"]  # factor 1 fixed beforehand, not tuned
    ov += [f"train.ema_decay={ema}"] if ema else []
    ov += ["train.carry_state=true"] if carry else []
    ov += [START[0] if start else "noise.init_std=[0.0, 0.0, 0.0]"]
    ov += [START[1] if start == "both" else "noise.pose_std=[0.0, 0.0, 0.0]"]
    ov += [f"data.camera_time_offset_s={cam}"] if cam else []
    return ov + [f"net.hetero={str(hetero).lower()}", f"net.clip_inputs={str(clip).lower()}"]


#: ``+start``: the start pose covariance and the additive pose noise begin training at small nonzero
#: values instead of 0 (the 1e-12 floor of a log-std, whose gradient 2 sigma^2 dL/d(sigma^2) is 0, so
#: training could never move them; every learned run kept init_std and pose_std at 1e-12). The values are
#: starting points only, both stay learned: 1 cm and 0.5 deg for the start pose, 1 cm/sqrt(s) and
#: 0.5 deg/sqrt(s) for the pose noise. Rule fixed before its first run: it replaces the config (its seed
#: the one with the lowest robot-4 ATE, its checkpoint committed whatever robot 5 gives) if over seeds 0-2
#: (a) its mean robot-4 ATE is at most 0.174 m (the selected candidate's 0.158 m plus 10 %) and (b) its mean
#: robot-4 pose NEES is inside the 95 % bounds [0.22, 9.35] (the selected candidate's: 26.8). Motivated by
#: the NEES profile of all five robots (results/studies/utias_cv/utias_cv_nees.md), robot 5 included: not a clean test.
#: Result: robot 4 NEES 1.85 +- 0.09 (inside) but ATE 0.182 +- 0.026 m (> 0.174): not adopted.
#: ``+init``: the start covariance alone (the pose noise stays 0), written after ``+start``'s result:
#: the NEES profile's start-up spike is the start covariance's, and ``+start`` changed the pose noise too.
#: The same rule, fixed before its first run (a second look at robot 4, so weaker evidence).
START = ("noise.init_std=[0.01, 0.01, 0.5]", "noise.pose_std=[0.01, 0.01, 0.5]")
#: ``+cam``: the measurement stamps shifted by this (``data.camera_time_offset_s``), the offset chosen on
#: robots 1-3 by the rule of ``scripts/studies/utias_latency_scan.py`` (results/studies/utias_latency_scan/utias_latency_scan.md: the lowest NIS
#: of the untrained hand-tuned filter). Part of it may be the commanded velocities' lag, which that filter does
#: not model and the learned one does. The first scan chose -0.25 s, half a grid step that put each reading
#: 12 or 13 steps back (the loader now refuses it); that candidate lost on robot 4 (0.195 / 0.231 / 0.171 m,
#: mean 0.199 against 0.165 m; robot 5, shown and not used, 0.514 +- 0.049 m). Its runs are in git history
#: (results/studies/utias_select/utias_select.json before this value); the re-run scan, whole steps only, chose -0.28 s.
CAM_OFFSET_S = -0.28

_BASE = {
    "no_range_bearing": dict(range_bearing=0),
    "nll0.05": dict(nll=0.05),
    "nll0.5": dict(nll=0.5),
    "nll1": dict(nll=1.0),
}
_VARIANTS = {  # name -> the keyword arguments of :func:`_overrides`
    **_BASE,
    **{f"{n}+val_windows": dict(kw, val_windows=True) for n, kw in _BASE.items()},
    "nll0.05+fej": dict(nll=0.05, fej=True),
    "nll0.5+fej": dict(nll=0.5, fej=True),
    "nll0.05+iekf3": dict(nll=0.05, iterations=3),
    "nll0.05+defer": dict(nll=0.05, defer=True),
    "nll0.5+defer": dict(nll=0.5, defer=True),
    "nll0.05+fej+defer": dict(nll=0.05, fej=True, defer=True),
    "nll0.05+iekf3+defer": dict(nll=0.05, iterations=3, defer=True),
    "nll0.05+fej+defer+hetero": dict(nll=0.05, fej=True, defer=True, hetero=True),
    "nll0.5+fej+defer+hetero": dict(nll=0.5, fej=True, defer=True, hetero=True),
    "nll0.05+iekf3+defer+hetero": dict(nll=0.05, iterations=3, defer=True, hetero=True),
    "nll0.05+fej+it3+defer+hetero": dict(nll=0.05, fej=True, iterations=3, iterate_when=1.0, defer=True, hetero=True),
    "nll0.05+fej+defer+hetero+ema": dict(nll=0.05, fej=True, defer=True, hetero=True, ema=0.95),
    "nll0.05+fej+defer+hetero+carry": dict(nll=0.05, fej=True, defer=True, hetero=True, carry=True),
    "nll0.05+fej+defer+hetero+clip": dict(nll=0.05, fej=True, defer=True, hetero=True, clip=True),
    "nll0.05+fej+defer+hetero+start": dict(nll=0.05, fej=True, defer=True, hetero=True, start="both"),
    "nll0.05+fej+defer+hetero+init": dict(nll=0.05, fej=True, defer=True, hetero=True, start="init"),
    "nll0.05+fej+defer+hetero+init+cam": dict(
        nll=0.05, fej=True, defer=True, hetero=True, start="init", cam=CAM_OFFSET_S
    ),
}
#: name -> overrides on top of CONFIG: the base candidates with whole-run validation on robot 4
#: and with windowed validation (``+val_windows``); the first-estimates Jacobian EKF (``+fej``),
#: the iterated EKF (``+iekf3``, 3 linearisations per update; ``+it3``: only the updates made while the
#: heading is poorly known, ``filter.iterate_when`` with deferral's factor 1), deferred landmark initialisation
#: (``+defer``) and the heteroscedastic noise net (``+hetero``); the rest the standard EKF. ``+ema``: robot 4
#: validates (and checkpoint.eqx keeps) the running average of the parameters (``train.ema_decay`` 0.95, about
#: the 19 steps of one epoch), against robot 4's epoch-to-epoch jumps. ``+carry``: each training robot is run
#: whole, its windows in order with the filter state carried over (``train.carry_state``), as robots 4 and 5
#: are evaluated, instead of 60 s windows that restart at the Vicon pose with an empty map. ``+clip``: the nets
#: see their inputs clipped to the training robots' range (``net.clip_inputs``; every other candidate ran
#: before the key existed, with the raw inputs).
CANDIDATES = {n: _overrides(**kw) for n, kw in _VARIANTS.items()}
KEYS = (
    "ate_rmse_m",
    "ate_aligned_rmse_m",
    "landmark_rmse_m",
    "landmarks_matched",
    "landmarks_spurious",
    "nees_mean",
    "nees_inside",
)


def log(msg):
    print(f"[utias_select] {msg}", flush=True)


def run_commands(name, seed, overrides, run_dir: Path):
    sets = [a for o in overrides + [f"train.seed={seed}", "output.plots=false"] for a in ("--set", o)]
    dslam = [sys.executable, "-m", "dslam.cli"]
    cmds = [dslam + ["train", CONFIG, *sets, "--out", str(run_dir)]]
    for r, spec in ((4, SELECT), (5, TEST)):
        cmds.append(
            dslam
            + [
                "eval",
                "--config",
                CONFIG,
                *sets,
                "--checkpoint",
                str(run_dir / "checkpoint.eqx"),
                "--data",
                spec,
                "--out",
                str(run_dir / f"eval{r}"),
            ]
        )
    return cmds


def run_config(seed, overrides):
    """The resolved config of one (candidate, seed) run."""
    from dslam.config import load_config

    return load_config(CONFIG, overrides + [f"train.seed={seed}", "output.plots=false"])


def committed_config_differs(stored: dict, seed, overrides) -> list:
    """Config keys on which a candidate's config as stored in ``utias_select.json`` (a nested
    dict, see :func:`write_report`) differs from what the candidate asks for now, the same test
    as :func:`stale_config` (keys added to the schema since then read as their defaults);
    ``["<unreadable: ...>"]`` if the stored config no longer loads."""
    from dslam.config.loader import ConfigError, config_from_dict

    try:
        was = config_from_dict(stored, "utias_select.json")
    except ConfigError as e:
        return [f"<unreadable: {e}>"]
    return _differs(was, seed, overrides, ignore=("train.seed",))  # stored once per candidate


def stale_config(run_dir: Path, seed, overrides) -> list:
    """Config keys on which a finished run's ``config.yaml`` differs from what the candidate
    asks for now (``[]``: the run can be reused)."""
    from dslam.config import load_config

    return _differs(load_config(str(run_dir / "config.yaml")), seed, overrides)


def _differs(was, seed, overrides, ignore=()) -> list:
    """Config keys on which ``was`` differs from the (candidate, seed) run's config, blind to
    where a run was written (``output.root``, ``name``)."""
    from dslam.learn.train import config_diff

    return config_diff(run_config(seed, overrides), was, ignore=("output.root", "name", *ignore))


def run_pinned(cmds: list, run_dir: Path, cpu, timeout, label: str, say=None) -> bool:
    """:func:`dslam.experiments.studies.jobs.run_pinned`, logging as this script."""
    return _jobs.run_pinned(cmds, run_dir, cpu, timeout, label, say=say or log)


def run_pool(jobs: list, n_jobs: int, run, label, say=None) -> list:
    """:func:`dslam.experiments.studies.jobs.run_pool`, logging as this script."""
    return _jobs.run_pool(jobs, n_jobs, run, label, say=say or log)


def parse_run_options(ap, argv):
    """The runner's options (--jobs, --timeout, --out: this study's folder)."""
    return _jobs.parse_run_options(ap, argv, out_default="results/studies/utias_select")


def run_job(job, cpu, timeout):
    """Run one (candidate, seed): train + two evals; True on success. A finished run is
    reused only if it was trained with the candidate's current config."""
    name, seed, overrides, run_dir = job
    if (run_dir / "eval5" / "summary.json").exists():
        diff = stale_config(run_dir, seed, overrides)
        if not diff:
            return True
        log(f"{name} seed {seed}: the finished run's config differs ({', '.join(diff)}): running it again")
        for f in ("last.eqx", "checkpoint.eqx", "eval5/summary.json"):
            (run_dir / f).unlink(missing_ok=True)
    return run_pinned(run_commands(name, seed, overrides, run_dir), run_dir, cpu, timeout, f"{name} seed {seed}")


def summary(run_dir: Path, r: int):
    s = json.loads((run_dir / f"eval{r}" / "summary.json").read_text())
    return {k: s.get(k) for k in KEYS} | {"learned": s.get("learned")}


def mean_std(xs):
    a = np.asarray([x for x in xs if x is not None], float)
    return (float(a.mean()), float(a.std())) if a.size else (None, None)


def finished(run_dir: Path, seed, overrides) -> bool:
    """A run that is complete (both evaluations written) and made with the candidate's config."""
    return (
        (run_dir / "eval4" / "summary.json").exists()
        and (run_dir / "eval5" / "summary.json").exists()
        and not stale_config(run_dir, seed, overrides)
    )


def committed_runs(out: Path) -> tuple[dict, dict]:
    """The runs of an earlier ``utias_select.json``, ``(name, seed) -> {"r4", "r5"}``, and the
    candidates' configs it stored, ``name -> nested dict`` (both ``{}`` if there is none)."""
    p = out / "utias_select.json"
    if not p.exists():
        return {}, {}
    js = json.loads(p.read_text())
    runs = {(n, int(s)): v for n, by_seed in js["runs"].items() for s, v in by_seed.items()}
    return runs, js.get("configs", {})


def collect(out: Path, seeds, ok: dict, say=None) -> dict:
    """name -> {seed: {"r4", "r5"} or None} for the report: the runs of this invocation (``ok``:
    (name, seed) -> success) and, so that running a few ``--candidates`` does not drop the others
    from the report, every other candidate's finished runs (:func:`finished`). The run folders
    are not committed; where one is missing (a fresh clone), the run is taken from the committed
    ``utias_select.json`` if the candidate's config stored there is the one it asks for now
    (:func:`committed_config_differs`). Every committed run left out is logged with the reason.
    A candidate with no run is left out."""
    say = say or log
    results, (old, old_cfg) = {}, committed_runs(out)
    for n, overrides in CANDIDATES.items():
        runs = {}
        for s in seeds:
            d = out / "utias_select" / n / f"seed{s}"
            good = ok[(n, s)] if (n, s) in ok else finished(d, s, overrides)
            runs[s] = {"r4": summary(d, 4), "r5": summary(d, 5)} if good else None
            if good or (n, s) not in old:
                continue
            why = (
                "run again this time"
                if (n, s) in ok
                else f"{d} exists (unfinished or stale)"
                if d.exists()
                else "no stored config"
                if n not in old_cfg
                else ", ".join(committed_config_differs(old_cfg[n], s, overrides))
            )
            if why:
                say(f"{n} seed {s}: the committed run is not reported ({why})")
            else:
                runs[s] = old[(n, s)]
        if any((n, s) in ok for s in seeds) or any(v is not None for v in runs.values()):
            results[n] = runs
    return results


#: The start candidates' rule (see START), fixed before they ran: one replaces the lowest-ATE
#: candidate (of the others) if its mean robot-4 ATE is at most HONEST_ATE_FACTOR times that
#: candidate's and its mean robot-4 pose NEES is inside the 95 % bounds of one step's 3-dof NEES;
#: a start candidate is never chosen by its ATE alone. The order below (the first that meets it)
#: was added after the runs; only '+init' meets it, so it decides nothing. Applied to every
#: candidate, the same rule picks the same one (tests/studies/test_utias_select.py checks it on the committed runs).
HONEST_RULE = ("nll0.05+fej+defer+hetero+start", "nll0.05+fej+defer+hetero+init")
HONEST_ATE_FACTOR = 1.10
#: Challengers of the selection (the rules above): their rule, fixed before they ran (in
#: scripts/studies/utias_latency_scan.py's docstring, before the scan), puts one in place of the selection if its mean
#: robot-4 ATE is lower than the selection's and its mean robot-4 pose NEES is inside the bounds; never chosen
#: by ATE alone.
CHALLENGERS = ("nll0.05+fej+defer+hetero+init+cam",)


def _first_meeting(names, done: dict, score: dict, best, n_seeds: int, ate_ok):
    """The first of ``names`` with all ``n_seeds`` runs whose mean robot-4 ATE passes
    ``ate_ok(its, best's)`` and whose mean robot-4 pose NEES is inside the 95 % bounds of one
    step's 3-dof NEES; else ``best``."""
    from dslam.metrics import chi2_bounds

    lo, hi = chi2_bounds(3)
    for n in names:
        if best is None or n not in score or len(done[n]) < n_seeds:
            continue
        nees = mean_std([v["r4"].get("nees_mean") for v in done[n].values()])[0]
        if ate_ok(score[n], score[best]) and nees is not None and lo <= nees <= hi:
            return n
    return best


def honest_override(done: dict, score: dict, best, n_seeds: int):
    """The candidate that :data:`HONEST_RULE` puts in place of ``best``, the lowest-ATE candidate
    outside the rule (``best`` itself if none): within HONEST_ATE_FACTOR of its ATE."""
    return _first_meeting(HONEST_RULE, done, score, best, n_seeds, lambda a, b: a <= HONEST_ATE_FACTOR * b)


def challenge(done: dict, score: dict, best, n_seeds: int):
    """The first of :data:`CHALLENGERS` that puts itself in place of ``best`` (the selection made by
    the rules before): a lower mean robot-4 ATE than ``best``'s; else ``best``."""
    return _first_meeting(CHALLENGERS, done, score, best, n_seeds, lambda a, b: a < b)


def proxy_correlation(done: dict, n_seeds: int):
    """Spearman rank correlations of robot 4's ATE with robot 5's: of the candidates' means (those
    with all ``n_seeds`` runs; robot-5 unaligned and aligned ATE) and of every run; None with fewer
    than 3 such candidates."""
    from scipy.stats import spearmanr

    def spearman(a, b):  # None where a side is constant (undefined)
        return None if np.ptp(a) == 0 or np.ptp(b) == 0 else float(spearmanr(a, b)[0])

    full = [runs for runs in done.values() if len(runs) == n_seeds]
    if len(full) < 3:
        return None

    def m(runs, r, k):
        return mean_std([v[r][k] for v in runs.values()])[0]

    r4 = [m(runs, "r4", "ate_rmse_m") for runs in full]
    per_run = [(v["r4"]["ate_rmse_m"], v["r5"]["ate_rmse_m"]) for runs in full for v in runs.values()]
    return {
        "candidates": len(full),
        "runs": len(per_run),
        "ate": spearman(r4, [m(runs, "r5", "ate_rmse_m") for runs in full]),
        "aligned": spearman(r4, [m(runs, "r5", "ate_aligned_rmse_m") for runs in full]),
        "per_run": spearman(*map(np.asarray, zip(*per_run))),
    }


def write_report(out: Path, results: dict, seeds, cmdline: str):
    from dslam.io import write_json, write_text

    done = {n: {s: v for s, v in runs.items() if v is not None} for n, runs in results.items()}
    score = {n: mean_std([v["r4"]["ate_rmse_m"] for v in runs.values()])[0] for n, runs in done.items() if runs}
    # the start candidates take part only through their own rule (HONEST_RULE), not by ATE alone
    plain = [n for n in score if n not in HONEST_RULE + CHALLENGERS]
    best = min(plain, key=lambda n: score[n]) if plain else None
    by_ate, best = best, honest_override(done, score, best, len(seeds))
    by_rules, best = best, challenge(done, score, best, len(seeds))
    rho = proxy_correlation(done, len(seeds))
    best_seed = None
    if best is not None:
        best_seed = min(done[best], key=lambda s: done[best][s]["r4"]["ate_rmse_m"])
    from dslam.config.loader import config_to_dict

    write_json(
        out / "utias_select.json",
        {
            "command": cmdline,
            "selected": best,
            "selected_seed": best_seed,
            "lowest_robot4_ate": by_ate,
            "before_challengers": by_rules,
            "robot4_robot5_rank_correlation": rho,
            "score_robot4_mean_ate": score,
            "runs": done,
            "candidates": {n: CANDIDATES[n] for n in results},
            # every reported run was made with its candidate's config (its
            # seed aside): checked against its folder, or against this
            "configs": {n: config_to_dict(run_config(0, CANDIDATES[n])) for n in results},
        },
    )
    from dslam.metrics import chi2_bounds

    lo, hi = chi2_bounds(3)
    f = lambda m_s: "–" if m_s[0] is None else f"{m_s[0]:.3f} ± {m_s[1]:.3f}"  # noqa: E731
    lines = [
        "# UTIAS: model selection on robot 4, test on robot 5",
        "",
        f"Command: `{cmdline}`. Every candidate is `{CONFIG}` plus its overrides; each seed is trained "
        "on Dataset1 robots 1-3 (robot 4 early-stops). Selection: the lowest mean robot-4 ATE over the "
        "seeds, then the seed with the lowest robot-4 ATE. Robot 5 is never used to choose; it is "
        "shown for every run. The start candidates' rule, fixed before they ran: "
        f"{' / '.join(HONEST_RULE)} replaces that choice if its mean robot-4 ATE is at most "
        f"{HONEST_ATE_FACTOR:.2f} times the choice's and its mean robot-4 pose NEES is inside the 95 % "
        f"bounds [{lo:.2f}, {hi:.2f}]. The challengers' rule, fixed before they ran: {' / '.join(CHALLENGERS)} "
        "replaces the choice made so far if, with all its seeds, its mean robot-4 ATE is lower and its mean "
        f"robot-4 pose NEES is inside those bounds. Mean ± std over the seeds. Runs this command did not make come from their "
        "run folders or from the earlier utias_select.json (made with the same config).",
        "",
        "| candidate | overrides | robot 4 ATE [m] (selection) | robot 5 ATE [m] | robot 5 ATE aligned [m] "
        "| robot 5 landmark RMSE [m] | robot 4 pose NEES | robot 5 pose NEES | runs |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for n in results:
        d = list(done[n].values())
        lines.append(
            f"| {n}{' **(selected)**' if n == best else ''} | `{' '.join(CANDIDATES[n])}` | "
            f"{f(mean_std([v['r4']['ate_rmse_m'] for v in d]))} | "
            f"{f(mean_std([v['r5']['ate_rmse_m'] for v in d]))} | "
            f"{f(mean_std([v['r5']['ate_aligned_rmse_m'] for v in d]))} | "
            f"{f(mean_std([v['r5']['landmark_rmse_m'] for v in d]))} | "
            f"{f(mean_std([v['r4'].get('nees_mean') for v in d]))} | "
            f"{f(mean_std([v['r5']['nees_mean'] for v in d]))} | {len(d)}/{len(seeds)} |"
        )
    lines += ["", "Per run (robot 4 ATE / robot 5 ATE / robot 5 aligned / robot 5 NEES):", ""]
    for n, runs in results.items():
        cells = []
        for s in seeds:
            v = runs.get(s)
            cells.append(
                f"seed {s}: "
                + (
                    "not run (failed twice)"
                    if v is None
                    else f"{v['r4']['ate_rmse_m']:.3f} / {v['r5']['ate_rmse_m']:.3f} / "
                    f"{v['r5']['ate_aligned_rmse_m']:.3f} / {v['r5']['nees_mean']:.1f}"
                )
            )
        lines.append(f"- {n}: " + "; ".join(cells))
    if rho is not None:
        g = lambda x: "undefined (a constant side)" if x is None else f"{x:+.2f}"  # noqa: E731
        lines += [
            "",
            f"How well robot 4 stands for robot 5: over the {rho['candidates']} candidates with all their "
            f"runs, the rank correlation (Spearman) of the mean robot-4 ATE with the mean robot-5 ATE is "
            f"{g(rho['ate'])} (with the robot-5 aligned ATE {g(rho['aligned'])}); over the "
            f"{rho['runs']} runs, robot 4 against robot 5 per run, {g(rho['per_run'])}. 1 would be a "
            "perfect stand-in, 0 none.",
        ]
    if best is not None:
        why = (
            ""
            if by_rules == by_ate
            else f" (the start candidates' rule, in place of {by_ate}: robot-4 ATE "
            f"{score[by_rules]:.3f} against {score[by_ate]:.3f} m)"
        )
        why = (
            why
            if best == by_rules
            else (
                f" (the challengers' rule, in place of {by_rules}{why}: robot-4 ATE "
                f"{score[best]:.3f} against {score[by_rules]:.3f} m)"
            )
        )
        lines += [
            "",
            f"Selected: **{best}**, seed {best_seed} (`results/studies/utias_select/utias_select/{best}/seed{best_seed}/`){why}.",
        ]
    write_text(out / "utias_select.md", "\n".join(lines) + "\n")
    return best, best_seed


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument("--candidates", nargs="+", default=list(CANDIDATES), choices=list(CANDIDATES))
    args = parse_run_options(ap, argv)
    out = Path(args.out)
    jobs = [(n, s, CANDIDATES[n], out / "utias_select" / n / f"seed{s}") for n in args.candidates for s in args.seeds]
    t0 = time.time()
    done = run_pool(
        jobs, args.jobs, lambda job, cpu: run_job(job, cpu, args.timeout), lambda job: f"{job[0]} seed {job[1]}"
    )
    ok = {(job[0], job[1]): r for job, r in zip(jobs, done)}
    results = collect(out, args.seeds, ok)
    from dslam.io import command_line

    cmdline = command_line("DSLAM_DATA=... python scripts/studies/utias_select.py", argv)
    best, seed = write_report(out, results, args.seeds, cmdline)
    log(f"selected {best} seed {seed}; wrote {out / 'utias_select.md'} ({time.time() - t0:.0f} s)")
    return 0 if all(ok.values()) else 1


if __name__ == "__main__":
    sys.exit(main())

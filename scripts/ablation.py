"""Ablation against the thesis baseline, on the held-out splits of the learning configs.

    DSLAM_DATA=../shared/datasets python scripts/ablation.py [--datasets carpark utias] [--seeds 0 1 2]
        [--epochs N] [--out results]

Rows: the thesis baseline (our EKF-SLAM with the reference settings), + the thesis's
post-hoc ANN (leave-one-landmark-out: inputs our SLAM map, targets the other
landmarks' truth; maps only), + learned noise, + neural motion correction,
+ measurement correction, + all (UTIAS also: + range-bearing polynomial, + all with the
FEJ filter). Columns: landmark RMSE, ATE (held-out part), pose
NEES, forward runtime; mean ± std over the seeds (``train.seed``: MLP initialisation
and window order).

Car park: trained on the first 55 % of the log (GPS only), selected on 55-70 %, scored
on the whole map (beacons) and the ATE of the last 30 %. UTIAS: trained on Dataset1
robots 1-3, selected on robot 4, scored on robot 5.
Writes ``results/ablation.md``, ``results/ablation.png`` and per-run folders under
``results/ablation/``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

DATASETS = {
    "carpark": {
        "config": "configs/carpark_learned.yaml",
        "test": "carpark",
        "ate": "ate_last30_rmse_m",
        "ate_label": "ATE last 30 % [m]",
        "baseline": "configs/carpark_thesis.yaml",
        "baseline_set": ["data.max_time_s=null"],
    },
    "utias": {
        "config": "configs/utias_learned.yaml",
        "test": "utias/MRCLAM_Dataset1/Robot5",
        "ate": "ate_rmse_m",
        "ate_label": "ATE robot 5 [m]",
        "baseline": "configs/utias.yaml",
        "baseline_set": [],
    },
}
OFF = [
    "net.motion=false",
    "net.measurement=false",
    "net.hetero=false",
    "net.lag=false",
    "net.learn_noise=false",
    "net.range_bearing=0",
]
#: the learned rows compare the parts on the standard EKF; the FEJ filter (filter.fej, in
#: configs/utias_learned.yaml) is a row of its own, and so is the deferred landmark
#: initialisation (assoc.defer_new, also in that config)
EKF = ["filter.fej=false", "assoc.defer_new=null"]
ALL = ["net.motion=true", "net.measurement=true", "net.learn_noise=true", "net.residual=true", "net.hetero=false"]
ROWS = [
    ("thesis baseline (EKF)", None),
    ("+ thesis post-hoc ANN", "ann"),
    ("+ learned noise", OFF + EKF + ["net.learn_noise=true"]),
    ("+ neural motion correction", OFF + EKF + ["net.motion=true", "net.residual=true"]),
    ("+ measurement correction", OFF + EKF + ["net.measurement=true", "net.residual=true"]),
    ("+ range-bearing polynomial", OFF + EKF + ["net.range_bearing=4"]),
    # every part on, whatever the dataset's config leaves out (the car park's has no measurement
    # correction and fixed noise), less the heteroscedastic net
    ("+ all", EKF + ALL),
    ("+ all, FEJ filter", ["filter.fej=true", "assoc.defer_new=null", "net.residual=true", "net.hetero=false"]),
    (
        "+ all, FEJ filter, deferred init",
        ["filter.fej=true", "assoc.defer_new=1.0", "net.residual=true", "net.hetero=false"],
    ),
]
#: rows that only make sense for some datasets (the camera's range error is UTIAS's; FEJ
#: was a UTIAS candidate, rejected on the car park's validation loss)
ONLY = {
    "+ range-bearing polynomial": ("utias",),
    "+ all, FEJ filter": ("utias",),
    "+ all, FEJ filter, deferred init": ("utias",),
}


def log(msg):
    print(f"[ablation] {msg}", flush=True)


def _motion_lag(name, overrides):
    """UTIAS keeps its lag with the motion correction (the README's delay)."""
    if name == "utias" and "net.motion=true" in overrides:
        return overrides + ["net.lag=true"]
    return overrides


def baseline_summary(ds, extra=()):
    """The untrained baseline filter (``ds["baseline"]`` with ``ds["baseline_set"]`` and ``extra``)
    on the test data: (config, sequence, result, summary)."""
    from dslam.config import load_config
    from dslam.experiments.run import execute, load_data, summarize

    base = load_config(ds["baseline"], ds["baseline_set"] + list(extra) + ["output.plots=false"])
    seq = load_data(base, ds["test"])
    res, rt, ct = execute(base, seq)
    return base, seq, res, summarize(seq, res, rt, ct)


def stamps_row(ds):
    """(label, override) of the untrained baseline with the learned config's laser time stamps
    (``data.laser_time_offset_s``), or None where the config keeps the stamps as logged."""
    from dslam.config import load_config

    off = load_config(ds["config"]).data.laser_time_offset_s
    if off == 0.0:
        return None
    return (f"+ the config's laser stamps ({1000 * off:+g} ms), untrained", f"data.laser_time_offset_s={off}")


def posthoc_ann(seq, res, seeds, epochs):
    """LOO thesis-ANN correction of the baseline map: held-out landmark RMSE per seed."""
    import jax
    from dslam import metrics
    from dslam.experiments.run import final_map
    from dslam.learn import thesis_ann as ta

    lms, _, _ = final_map(res)
    rep = metrics.match_landmarks(lms, seq.truth.landmarks, radius=1.0)
    ie, it = np.array(rep["pairs"]).T
    out = []
    for s in seeds:
        rb = ta.loo_protocol(lms[ie], seq.truth.landmarks[it], jax.random.PRNGKey(100 + s), n_seeds=2, epochs=epochs)
        out.append(rb["rows"][1]["rmse"][0])
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--datasets", nargs="+", default=list(DATASETS))
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    ap.add_argument(
        "--epochs", nargs="*", default=[], metavar="DATASET=N", help="override train.epochs per dataset, e.g. utias=4"
    )
    ap.add_argument("--ann-epochs", type=int, default=20_000)
    ap.add_argument("--out", default="results")
    ap.add_argument(
        "--skip-missing",
        action="store_true",
        help="do not train: use finished runs only and mark the others as not run",
    )
    args = ap.parse_args(argv)
    import json
    import jax

    jax.config.update("jax_enable_x64", True)
    from dslam.config import config_hash, load_config
    from dslam.io import save_figure, write_json, write_text
    from dslam.learn.train import evaluate, train

    out = Path(args.out)
    epochs = dict(e.split("=") for e in args.epochs)
    t0 = time.time()
    table = {}
    for name in args.datasets:
        ds = DATASETS[name]
        log(f"{name}: baseline ...")
        _, seq, res, s0 = baseline_summary(ds)
        rows = {}
        rows["thesis baseline (EKF)"] = [s0] * len(args.seeds)
        ann = posthoc_ann(seq, res, args.seeds, args.ann_epochs)
        rows["+ thesis post-hoc ANN"] = [dict(s0, landmark_rmse_m=a) for a in ann]
        stamps = stamps_row(ds)
        if stamps is not None:  # the learned rows read the laser as the config does; this row alone
            rows[stamps[0]] = [baseline_summary(ds, [stamps[1]])[3]] * len(args.seeds)
        for label, ov in ROWS[2:]:
            if name not in ONLY.get(label, (name,)):
                continue
            rows[label] = []
            for seed in args.seeds:
                overrides = _motion_lag(name, list(ov)) + [f"train.seed={seed}", "output.plots=false"]
                if name in epochs:
                    overrides.append(f"train.epochs={epochs[name]}")
                cfg = load_config(ds["config"], overrides)
                run_dir = out / "ablation" / name / label.strip("+ ").replace(" ", "_") / f"seed{seed}"
                done = run_dir / "eval" / "summary.json"
                stamp = run_dir / "config_hash.txt"  # the config the finished run was made with
                fresh = done.exists() and stamp.exists() and stamp.read_text().strip() == config_hash(cfg)
                if done.exists() and not fresh:
                    log(
                        f"{name} / {label} / seed {seed}: the finished run in {run_dir} was made with another "
                        f"config (or before runs were stamped with theirs): not reused"
                    )
                if fresh:  # resumable: a finished run of this config is not repeated
                    s = json.loads(done.read_text())
                    log(f"{name} / {label} / seed {seed}: done earlier ({done})")
                elif args.skip_missing:
                    log(f"{name} / {label} / seed {seed}: NOT RUN (no {done})")
                    rows.setdefault("_missing", []).append(f"{label} seed {seed}")
                    continue
                else:
                    log(f"{name} / {label} / seed {seed}: training ({time.time() - t0:.0f} s)")
                    train(cfg, out_dir=run_dir, log=lambda m: None)
                    s = evaluate(
                        cfg, run_dir / "checkpoint.eqx", spec=ds["test"], out_dir=run_dir / "eval", log=lambda m: None
                    )
                    write_text(stamp, config_hash(cfg) + "\n")
                log(f"    landmark RMSE {s['landmark_rmse_m']}, {ds['ate']} {s[ds['ate']]}, NEES {s['nees_mean']}")
                rows[label].append(s)
        table[name] = rows
        write_json(out / "ablation" / f"{name}.json", {k: v for k, v in rows.items() if k != "_missing"})

    for name in DATASETS:  # earlier runs of the other datasets are kept
        path = out / "ablation" / f"{name}.json"
        if name not in table and path.exists():
            table[name] = json.loads(path.read_text())
    table = {k: table[k] for k in DATASETS if k in table}
    # ---- markdown + figure
    cols = [
        ("landmark_rmse_m", "landmark RMSE [m]"),
        (None, "ATE"),
        ("nees_mean", "pose NEES"),
        ("runtime_s", "forward [s]"),
    ]
    lines = [
        "# Ablation against the thesis baseline",
        "",
        "Command: `DSLAM_DATA=... python scripts/ablation.py --datasets carpark utias --seeds 0 1 2 "
        "--epochs utias=4` (run per dataset; each dataset's runs are in `results/ablation/<dataset>.json`). "
        "Mean ± std over the seeds; held-out splits (car park: map vs the beacons, ATE on the last 30 % "
        "never used in training or selection; UTIAS: robot 5). The post-hoc ANN changes only the map "
        "(leave-one-landmark-out, scored on the held-out landmark).",
        "",
    ]
    for name, rows in table.items():
        ds = DATASETS[name]
        lines += [
            f"## {name}",
            "",
            "| variant | " + " | ".join(ds["ate_label"] if k is None else lab for k, lab in cols) + " |",
            "|---|" + "---|" * len(cols),
        ]
        missing = rows.pop("_missing", [])
        for label, ss in rows.items():
            if not ss:
                lines.append(f"| {label} | not run | | | |")
                continue
            cells = []
            for k, _ in cols:
                vals = np.array([s.get(ds["ate"] if k is None else k) for s in ss], dtype=float)
                cells.append(f"{np.nanmean(vals):.3f} ± {np.nanstd(vals):.3f}" if np.isfinite(vals).any() else "–")
            n_txt = f" (n={len(ss)})" if len(ss) != len(args.seeds) else ""
            lines.append(f"| {label}{n_txt} | " + " | ".join(cells) + " |")
        if missing:
            lines += [
                "",
                "Not run: " + ", ".join(missing) + " — these trainings hung inside XLA (every thread "
                "asleep, 0 % CPU) and were killed; see README 'Known problems'.",
            ]
        if name == "carpark":
            stamps = stamps_row(ds)
            lines += [
                "",
                "Car-park rows train with the config's loss (GPS pose, pose NLL 0.05, innovation NLL 0.1: "
                "`configs/carpark_learned.yaml`) and, like every row here, without its heteroscedastic "
                "noise (`net.hetero`); the config itself and its seeds are in the README's results table."
                + (
                    ""
                    if stamps is None
                    else f" The learned rows read the laser as the config does (`{stamps[1]}`); the baseline and "
                    "ANN rows keep the stamps as logged, and the untrained row between them has the config's."
                ),
            ]
        if name == "utias":
            lines += [
                "",
                "UTIAS rows here train 4 epochs (time) and all read the data as "
                "`configs/utias_learned.yaml` does (stale repeats dropped; the baseline row is the hand-tuned "
                "`configs/utias.yaml`, which keeps them). The learned rows run the standard EKF, the last "
                "two the FEJ filter of the config (`filter.fej`), without and with its deferred landmark "
                'initialisation (`assoc.defer_new`). "+ all" leaves out the heteroscedastic noise '
                "(`net.hetero`), which the config has. Every learned row starts from the config's start "
                "covariance (`noise.init_std`); rows that do not learn the noise keep it there. The full "
                "config's selection over seeds and its robot-5 numbers are in [utias_select.md](studies/utias_select/utias_select.md).",
            ]
        lines += [
            "",
            "forward [s]: the wall time of one evaluation run, measured while other jobs may share the "
            "cores; not a benchmark (those are `scripts/bench*.py`, under `results/bench*.json`).",
        ]
        lines.append("")
    write_text(out / "ablation.md", "\n".join(lines) + "\n")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(len(table), 2, figsize=(12, 3.8 * len(table)), squeeze=False)
    for r, (name, rows) in enumerate(table.items()):
        ds = DATASETS[name]
        labels = list(rows)
        for c, (key, lab) in enumerate([("landmark_rmse_m", "landmark RMSE [m]"), (ds["ate"], ds["ate_label"])]):
            vals = [np.array([s.get(key) for s in rows[l]] or [np.nan], dtype=float) for l in labels]
            axes[r, c].bar(
                range(len(labels)),
                [np.nanmean(v) for v in vals],
                yerr=[np.nanstd(v) for v in vals],
                color=["0.5", "0.7"] + ["C0"] * (len(labels) - 2),
                capsize=3,
            )
            axes[r, c].set_xticks(range(len(labels)))
            axes[r, c].set_xticklabels([l.replace("+ ", "+\n") for l in labels], fontsize=7)
            axes[r, c].set_title(f"{name}: {lab}")
            axes[r, c].grid(axis="y", alpha=0.3)
    fig.tight_layout()
    save_figure(fig, out / "ablation.png")
    plt.close(fig)
    log(f"wrote {out / 'ablation.md'} and {out / 'ablation.png'} ({time.time() - t0:.0f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

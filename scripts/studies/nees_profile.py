"""Where in a run the pose NEES fails: the same NEES as ``summary.json``, over time.

    python scripts/studies/nees_profile.py RUN_DIR_OR_TRAJECTORY [...] [--labels A B ...] [--bins 10]
        [--skip-s 1.0] [--out results/studies/utias_cv/nees_profile.md]

Each argument is a ``trajectory.npz`` written by ``dslam run`` / ``dslam eval`` (or the folder
holding one). For each, the per-step NEES is :func:`dslam.metrics.pose_nees` (the values whose
mean ``summary.json`` reports as ``nees_mean``) and the report gives its mean over the whole
run, over the first ``--skip-s`` seconds, after them, and over ``--bins`` equal time bins, with
the 95 % bounds of one step's value. This is a diagnosis of where the covariances are not
honest; the target's number stays the whole run's mean. Writes ``--out``, ``<out>.json`` and
``<out>.png`` (the NEES over time, one line per run, log scale, the bounds shaded).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np


def per_step(path: Path) -> tuple[np.ndarray, np.ndarray, int]:
    """(t - t0 (T,), per-step NEES (T,), dof) of one ``trajectory.npz``; SystemExit naming the
    file when it is missing or holds no ground-truth pose."""
    from dslam import metrics
    from dslam.metrics import GroundTruth

    path = Path(path)
    if path.is_dir():
        path = path / "trajectory.npz"
    if not path.is_file():
        raise SystemExit(f"nees_profile: {path} not found (dslam run / dslam eval write it)")
    d = np.load(path)
    missing = [
        k for k in ("t", "pose", "pose_cov", "true_pose", "true_pose_mask", "true_heading_mask") if k not in d.files
    ]
    if missing:
        raise SystemExit(
            f"nees_profile: {path}: no {', '.join(missing)} (a run without ground truth, or one "
            "written before trajectory.npz held true_heading_mask: run its dslam eval again)"
        )
    m = np.asarray(d["true_pose_mask"], bool)
    hm = np.asarray(d["true_heading_mask"], bool)
    gt = GroundTruth(np.asarray(d["true_pose"], np.float64), m, hm, np.zeros((0, 2)), np.zeros(0, int))
    if not m.any():
        raise SystemExit(f"nees_profile: {path}: no step has a ground-truth pose")
    n, k = metrics.pose_nees_main(d["pose"], d["pose_cov"], gt)  # the NEES summary.json tests
    t = np.asarray(d["t"], np.float64)
    return t - t[0], n, k


def profile(t: np.ndarray, n: np.ndarray, dof: int, bins: int, skip_s: float) -> dict:
    """Means of the per-step NEES ``n`` (NaN: no value) over the run, its first ``skip_s``
    seconds, the rest, and ``bins`` equal time bins; the 95 % bounds of one step."""
    from dslam import metrics

    lo, hi = metrics.chi2_bounds(dof, 1)

    def mean(sel):
        v = n[sel & np.isfinite(n)]
        return float(v.mean()) if v.size else None

    edges = np.linspace(0.0, t[-1], bins + 1)
    idx = np.clip(np.searchsorted(edges, t, side="right") - 1, 0, bins - 1)
    return {
        "dof": dof,
        "lo": lo,
        "hi": hi,
        "whole": mean(np.ones_like(t, bool)),
        "first": mean(t < skip_s),
        "after": mean(t >= skip_s),
        "skip_s": skip_s,
        "edges_s": edges.tolist(),
        "bins": [mean(idx == b) for b in range(bins)],
    }


def report(labels, profiles) -> list:
    f = lambda v: "–" if v is None else (f"{v:.3g}" if v >= 1e3 else f"{v:.2f}")  # noqa: E731
    p0 = profiles[0]
    lines = [
        "# Pose NEES over time",
        "",
        f"Per-step NEES as in `summary.json` (`dslam.metrics.pose_nees`), {p0['dof']} dof: one step's 95 % "
        f"bounds [{p0['lo']:.2f}, {p0['hi']:.2f}], a consistent filter's mean {p0['dof']}. The target's "
        "number is the whole run's mean; the columns after it say where that mean comes from.",
        "",
        f"| run | whole run | first {p0['skip_s']:g} s | after {p0['skip_s']:g} s | "
        + " | ".join(f"bin {b + 1}" for b in range(len(p0["bins"])))
        + " |",
        "|---|---|---|---|" + "---|" * len(p0["bins"]),
    ]
    for lab, p in zip(labels, profiles):
        lines.append(
            f"| {lab} | {f(p['whole'])} | {f(p['first'])} | {f(p['after'])} | "
            + " | ".join(f(v) for v in p["bins"])
            + " |"
        )
    return lines + ["", f"Bins: {len(p0['bins'])} equal parts of each run's duration.", ""]


def plot(labels, series, profiles, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from dslam.io import save_figure

    fig, ax = plt.subplots(figsize=(8, 4))
    p0 = profiles[0]
    ax.axhspan(p0["lo"], p0["hi"], color="0.85", label="95 % bounds of one step")
    for lab, (t, n) in zip(labels, series):
        w = max(1, len(t) // 2000)  # a running mean, to see through the noise
        ok = np.isfinite(n)
        k = np.convolve(np.where(ok, n, 0.0), np.ones(w), "same") / np.maximum(np.convolve(ok, np.ones(w), "same"), 1)
        ax.plot(t, np.where(ok, k, np.nan), lw=0.8, label=lab)
    ax.set(xlabel="time from the start [s]", ylabel="pose NEES (running mean)", yscale="log")
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, path)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", nargs="+", type=Path)
    ap.add_argument("--labels", nargs="+", default=None)
    ap.add_argument("--bins", type=int, default=10)
    ap.add_argument("--skip-s", type=float, default=1.0)
    ap.add_argument("--out", type=Path, default=Path("results/studies/utias_cv/nees_profile.md"))
    args = ap.parse_args(argv)
    labels = args.labels or [str(r) for r in args.runs]
    if len(labels) != len(args.runs):
        ap.error(f"{len(labels)} --labels for {len(args.runs)} runs")
    if args.bins < 1:
        ap.error("--bins must be >= 1")
    from dslam.io import command_line, write_report

    series, profiles = [], []
    for r in args.runs:
        t, n, dof = per_step(r)
        series.append((t, n))
        profiles.append(profile(t, n, dof, args.bins, args.skip_s))
    if len({p["dof"] for p in profiles}) > 1:
        raise SystemExit("nees_profile: the runs' NEES have different dof; profile them separately")
    cmd = command_line("python scripts/studies/nees_profile.py", argv)
    png = args.out.with_suffix(".png")
    lines = report(labels, profiles)
    lines[1:1] = ["", f"Command: `{cmd}`.", "", f"![NEES over time]({png.name})"]
    plot(labels, series, profiles, png)
    write_report(args.out, lines, {"command": cmd, "runs": dict(zip(labels, profiles))})
    print("\n".join(lines))
    return 0


if __name__ == "__main__":
    sys.exit(main())

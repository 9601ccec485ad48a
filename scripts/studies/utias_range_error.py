"""UTIAS MRCLAM: the camera's range error as a function of the bearing, per robot.

    DSLAM_DATA=../shared/datasets python scripts/studies/utias_range_error.py [--dataset MRCLAM_Dataset1]
        [--robots 1 2 3 4 5] [--out results/studies/utias_range_error]

For every landmark measurement, the true range and bearing from the Vicon pose and the
surveyed landmark (Dataset1's swap fixed by the loader); the relative range error
``range / true - 1`` and the bearing error, binned by the true bearing (5 deg bins,
medians; gross outliers with |range error| > 0.5 m left out of the medians).
This analysis is what ``net.range_bearing`` (a range scale polynomial in the bearing,
learned through the filter) models. Analysis only: no learned model reads these numbers.
Writes ``results/studies/utias_range_error/utias_range_error.md`` and ``results/studies/utias_range_error/utias_range_error.png``.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

BINS_DEG = np.arange(-35, 36, 5)


def errors(seq):
    """(true bearing, relative range error, bearing error) [rad, -, rad] of every measurement."""
    from dslam.metrics import wrap_angle

    st, g = seq.steps, seq.truth.pose
    lm = {int(i): x for i, x in zip(seq.truth.landmark_ids, seq.truth.landmarks)}
    k, j = np.nonzero(st.z_mask)
    z = st.z[k, j]
    xy = np.array([lm[int(i)] for i in st.z_id[k, j]])
    d = xy - g[k, :2]
    r_true = np.hypot(d[:, 0], d[:, 1])
    b_true = wrap_angle(np.arctan2(d[:, 1], d[:, 0]) - g[k, 2])
    ok = np.abs(z[:, 0] - r_true) <= 0.5
    return b_true[ok], z[ok, 0] / r_true[ok] - 1.0, wrap_angle(z[ok, 1] - b_true[ok])


def binned(b, e, min_count=20):
    lo = np.radians(BINS_DEG[:-1])
    hi = np.radians(BINS_DEG[1:])
    out = []
    for a, c in zip(lo, hi):
        sel = (b >= a) & (b < c)
        out.append(float(np.median(e[sel])) if sel.sum() >= min_count else np.nan)
    return np.array(out)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--dataset", default="MRCLAM_Dataset1")
    ap.add_argument("--robots", type=int, nargs="+", default=[1, 2, 3, 4, 5])
    ap.add_argument("--out", default="results/studies/utias_range_error")
    args = ap.parse_args(argv)
    from dslam.data.registry import load_sequence
    from dslam.io import command_line, save_figure, write_text

    centres = (BINS_DEG[:-1] + BINS_DEG[1:]) / 2
    rows = {}
    for r in args.robots:
        seq = load_sequence(f"utias/{args.dataset}/Robot{r}")
        b, er, eb = errors(seq)
        rows[r] = (binned(b, er), binned(b, eb), b.size)
    cmd = command_line("DSLAM_DATA=... python scripts/studies/utias_range_error.py", argv)
    lines = [
        f"# UTIAS {args.dataset}: range error against the bearing",
        "",
        f"Command: `{cmd.strip()}`. Median relative range error `range / true - 1` [%] per 5° bin of the true "
        "bearing (Vicon pose + surveyed landmarks; |error| > 0.5 m left out; bins with < 20 measurements "
        "blank). The error is the same shape on every robot: a few % long at the image centre, ~10 % "
        "short at ±30°, i.e. ~0.7 m at 7 m. `net.range_bearing` learns it through the filter from the "
        "training robots' Vicon poses alone (no landmark truth).",
        "",
        "| robot | measurements | " + " | ".join(f"{c:+.1f}°" for c in centres) + " |",
        "|---|---|" + "---|" * len(centres),
    ]
    for r, (er, _, n) in rows.items():
        lines.append(f"| {r} | {n} | " + " | ".join("" if np.isnan(x) else f"{100 * x:+.1f}" for x in er) + " |")
    lines += [
        "",
        "Median bearing error [deg] per bin:",
        "",
        "| robot | " + " | ".join(f"{c:+.1f}°" for c in centres) + " |",
        "|---|" + "---|" * len(centres),
    ]
    for r, (_, eb, _) in rows.items():
        lines.append(f"| {r} | " + " | ".join("" if np.isnan(x) else f"{np.degrees(x):+.2f}" for x in eb) + " |")
    out = Path(args.out)
    write_text(out / "utias_range_error.md", "\n".join(lines) + "\n")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(11, 3.8))
    for r, (er, eb, _) in rows.items():
        ax[0].plot(centres, 100 * er, "o-", label=f"robot {r}")
        ax[1].plot(centres, np.degrees(eb), "o-", label=f"robot {r}")
    ax[0].set(xlabel="true bearing [deg]", ylabel="median range / true - 1 [%]", title="range error")
    ax[1].set(xlabel="true bearing [deg]", ylabel="median bearing error [deg]", title="bearing error")
    for a in ax:
        a.grid(alpha=0.3)
        a.legend(fontsize=7)
    fig.tight_layout()
    save_figure(fig, out / "utias_range_error.png")
    plt.close(fig)
    print(f"wrote {out / 'utias_range_error.md'} and {out / 'utias_range_error.png'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

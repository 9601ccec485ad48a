"""Figures: the map (paths, landmarks, 2-sigma ellipses)."""

from __future__ import annotations

import numpy as np

from dslam.io import save_figure


def pyplot():
    """``matplotlib.pyplot`` with the non-interactive Agg backend: matplotlib is imported when a
    figure is drawn, not with the package (a run with ``output.plots: false`` never loads it)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def ellipse_points(mean, cov, nsigma=2.0, n=48):
    """(n, 2) points of the ``nsigma`` ellipse of a 2-D Gaussian."""
    vals, vecs = np.linalg.eigh(0.5 * (cov + cov.T))
    vals = np.clip(vals, 0.0, None)
    a = np.linspace(0, 2 * np.pi, n)
    circle = np.stack([np.cos(a), np.sin(a)], 1)
    return mean + nsigma * (circle * np.sqrt(vals)) @ vecs.T


def plot_map(
    path,
    est_pose,
    lm_est,
    lm_cov,
    true_pose=None,
    true_mask=None,
    lm_true=None,
    reference_lm=None,
    title="",
    est_label="estimated path",
    reference_pose=None,
    reference_mask=None,
    reference_label="reference",
):
    """Save a map figure.

    est_pose (T,3); lm_est (K,2); lm_cov (K,2,2); true_pose (T,3) with true_mask (T,);
    lm_true (L,2) ground-truth landmarks; reference_lm (R,2) a non-truth reference map and
    reference_pose (T,3) with reference_mask (T,) its path (e.g. a batch smoother's solution).
    """
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(7, 7))
    if true_pose is not None:
        m = np.ones(len(true_pose), bool) if true_mask is None else np.asarray(true_mask, bool)
        ax.plot(true_pose[m, 0], true_pose[m, 1], "-", color="0.55", lw=1.2, label="true path (GT/GPS)")
    if reference_pose is not None:
        m = np.ones(len(reference_pose), bool) if reference_mask is None else np.asarray(reference_mask, bool)
        ax.plot(
            reference_pose[m, 0],
            reference_pose[m, 1],
            "-",
            color="tab:green",
            lw=1.2,
            alpha=0.8,
            label=f"{reference_label} path",
        )
    ax.plot(est_pose[:, 0], est_pose[:, 1], "-", color="tab:blue", lw=1.0, label=est_label)
    if lm_true is not None and len(lm_true):
        ax.plot(lm_true[:, 0], lm_true[:, 1], "k*", ms=9, label="true landmarks")
    if reference_lm is not None and len(reference_lm):
        ax.plot(reference_lm[:, 0], reference_lm[:, 1], "x", color="tab:green", ms=5, label=f"{reference_label} map")
    if len(lm_est):
        ax.plot(lm_est[:, 0], lm_est[:, 1], "o", mfc="none", color="tab:red", ms=6, label="estimated landmarks")
        for mu, c in zip(lm_est, lm_cov):
            e = ellipse_points(mu, c)
            ax.plot(e[:, 0], e[:, 1], "-", color="tab:red", lw=0.7)
    ax.set_aspect("equal")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.grid(alpha=0.3)
    ax.set_title(title + ("\n" if title else "") + "ellipses: 2-sigma")
    ax.legend(loc="best", fontsize=8)
    save_figure(fig, path)
    plt.close(fig)

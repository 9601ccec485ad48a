"""The thesis's published car-park tables, and ours beside them.

Tables 5.1-5.3 of the thesis (beacon order as printed there); the same numbers
are in ``../shared/thesis/table_5_2_and_5_3.csv`` (a test checks they agree).
Errors are 2-D Euclidean distances to the surveyed beacons (``estbeac``) and the
thesis's own per-coordinate ``1/2 (t - y)^2``.
"""

from __future__ import annotations

import numpy as np

from dslam import metrics

#: Table 5.1 "original landmarks" (= estbeac), in the thesis's row order [m].
ORIGINAL = np.array(
    [
        (12.4595, -4.7855),
        (-3.6468, -2.1185),
        (2.8953, -4.0353),
        (2.8116, -14.2272),
        (1.9698, -23.4219),
        (-5.4175, -22.2045),
        (-4.6090, -14.1417),
        (-3.5045, -10.3083),
        (2.2772, 5.5880),
        (7.3714, 15.3067),
        (9.9489, 6.9239),
        (2.9600, 7.8134),
        (4.0361, 11.6744),
        (14.6249, 13.6736),
        (5.7161, 16.4315),
    ]
)
#: Table 5.2 "Result SLAM".
THESIS_SLAM = np.array(
    [
        (12.7469, -4.5523),
        (-3.4058, -2.4774),
        (3.1617, -4.1894),
        (3.4410, -14.3665),
        (2.6571, -23.5377),
        (-4.6989, -22.1780),
        (-3.8439, -14.1231),
        (-2.7557, -10.3124),
        (2.4300, 5.3932),
        (7.4179, 15.1981),
        (10.1005, 6.8314),
        (3.1211, 7.6474),
        (4.1137, 11.5021),
        (14.6718, 13.6532),
        (5.7266, 16.2963),
    ]
)
#: Table 5.3 "Result ANN" (first training run).
THESIS_ANN = np.array(
    [
        (12.7458, -4.5565),
        (-3.4060, -2.4775),
        (3.1614, -4.1883),
        (3.4416, -14.3665),
        (2.6598, -23.5397),
        (-4.6974, -22.1774),
        (-3.8444, -14.1219),
        (-2.7562, -10.3115),
        (2.4301, 5.3934),
        (7.4178, 15.1993),
        (10.1020, 6.8306),
        (3.1220, 7.6476),
        (4.1140, 11.5027),
        (14.6719, 13.6533),
        (5.7253, 16.2987),
    ]
)


def half_sq_errors(true, est):
    """The thesis's per-coordinate 'error' 1/2 (t - y)^2: (N, 2)."""
    return 0.5 * (np.asarray(true) - np.asarray(est)) ** 2


def match_to_original(landmarks, radius: float = 1.0):
    """Our landmarks (K, 2) matched one-to-one to the 15 beacons (thesis order).

    Returns (est (15, 2) with NaN rows for unmatched beacons, report dict).
    """
    rep = metrics.match_landmarks(np.asarray(landmarks).reshape(-1, 2), ORIGINAL, radius=radius)
    est = np.full_like(ORIGINAL, np.nan)
    for i_est, i_true in rep["pairs"]:
        est[i_true] = landmarks[i_est]
    return est, rep


def _stats(err):
    """(RMSE, mean, max) of the finite errors; NaNs when there are none (no beacon matched)."""
    err = err[np.isfinite(err)]
    if err.size == 0:
        return float("nan"), float("nan"), float("nan")
    return float(np.sqrt(np.mean(err**2))), float(np.mean(err)), float(np.max(err))


def _num(x: float, fmt: str) -> str:
    return "–" if not np.isfinite(x) else format(x, fmt)


def table_5_2_markdown(landmarks, label: str = "dslam", note: str = "") -> str:
    """Markdown: original beacons, the thesis's SLAM result and ``landmarks`` side by side."""
    est, rep = match_to_original(landmarks)
    e_th = np.linalg.norm(THESIS_SLAM - ORIGINAL, axis=1)
    e_us = np.linalg.norm(est - ORIGINAL, axis=1)
    lines = [f"# Table 5.2 reproduced: the thesis's EKF-SLAM map and {label}'s", ""]
    if note:
        lines += [note, ""]
    lines += [
        "| beacon | original x | original y | thesis x | thesis y | thesis err [m] | "
        f"{label} x | {label} y | {label} err [m] |",
        "|---|---|---|---|---|---|---|---|---|",
    ]
    for i in range(len(ORIGINAL)):
        ours = (
            "| – | – | unmatched"
            if not np.isfinite(e_us[i])
            else f"| {est[i, 0]:.4f} | {est[i, 1]:.4f} | {e_us[i]:.3f}"
        )
        lines.append(
            f"| {i + 1} | {ORIGINAL[i, 0]:.4f} | {ORIGINAL[i, 1]:.4f} | {THESIS_SLAM[i, 0]:.4f} | "
            f"{THESIS_SLAM[i, 1]:.4f} | {e_th[i]:.3f} {ours} |"
        )
    r_th, m_th, x_th = _stats(e_th)
    r_us, m_us, x_us = _stats(e_us)
    hs_th = half_sq_errors(ORIGINAL, THESIS_SLAM).mean(axis=0)
    ok = np.isfinite(est[:, 0])
    hs_us = half_sq_errors(ORIGINAL[ok], est[ok]).mean(axis=0) if ok.any() else np.full(2, np.nan)
    lines += [
        "",
        "| map | beacons matched (≤ 1 m) | RMSE [m] | mean [m] | max [m] | mean ½(t−y)² x | mean ½(t−y)² y |",
        "|---|---|---|---|---|---|---|",
        f"| thesis Table 5.2 | 15 | {r_th:.3f} | {m_th:.3f} | {x_th:.3f} | {hs_th[0]:.4f} | {hs_th[1]:.4f} |",
        f"| {label} | {rep['matched']} | {_num(r_us, '.3f')} | {_num(m_us, '.3f')} | {_num(x_us, '.3f')} | "
        f"{_num(hs_us[0], '.4f')} | {_num(hs_us[1], '.4f')} |",
        "",
        f"{label}: {len(landmarks)} landmarks in the map, {rep['spurious']} not matched to a beacon "
        f"(spurious); {rep['missed']} beacons missed. Reference EKF-SLAM published with the dataset: "
        "RMSE 0.167 m (mean 0.149, max 0.266), 19 landmarks of which 4 spurious.",
    ]
    return "\n".join(lines) + "\n"

"""Where and why the learned model loses the map on ``victoria_park/noassoc`` (diagnosis; reads
the batch reference and the full file's ids, so it is for understanding only, never selection).

    DSLAM_DATA=... python scripts/studies/victoria_park_noassoc_diag.py [--set KEY=VALUE ...]

Prints the first steps where the pose error against the reference passes 1, 3, 5, 10 m, the
association decisions per window of 250 steps (updates / new / ambiguous / dropped / deferred),
the duplicates (a NEW decision for an observation whose true landmark was already mapped),
and the wrong updates (an update of a landmark created by another true id).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--config", default="configs/victoria_park_learned.yaml")
    ap.add_argument("--checkpoint", default="results/victoria_park_learned/checkpoint.eqx")
    ap.add_argument("--set", dest="overrides", action="append", default=[])
    ap.add_argument("--window", type=int, default=250)
    ap.add_argument("--detail", type=int, nargs="*", default=[], help="print every observation in [a, b)")
    args = ap.parse_args(argv)
    from jcbb_bench import true_ids

    from dslam.config import load_config
    from dslam.experiments.run import enable_x64_if_needed, execute, load_data, summarize
    from dslam.filter.state import AMBIGUOUS, DEFERRED, DROPPED, NEW, UPDATE
    from dslam.learn.train import eval_model

    from dslam.learn.evaluation import calibrated_config

    cfg = load_config(args.config, ["assoc.mode=jcbb", "output.plots=false"] + args.overrides)
    enable_x64_if_needed(cfg)
    model, header, _ = eval_model(cfg, args.checkpoint)
    cfg = calibrated_config(cfg, header, print)  # as dslam eval: the checkpoint's odometry scale, if any
    seq = load_data(cfg, "victoria_park/noassoc")
    full = load_data(cfg, "victoria_park/full")
    ids = true_ids(seq.steps, full.steps)
    res, rt, ct = execute(cfg, seq, model=model)
    s = summarize(seq, res, rt, ct, assoc_mode="jcbb")
    print(
        {
            k: s.get(k)
            for k in s
            if k.startswith("reference_pose_rmse")
            or k.endswith("_within_m")
            or k
            in (
                "reference_landmarks_matched",
                "reference_landmarks_spurious",
                "obs_update",
                "obs_new",
                "obs_ambiguous",
                "obs_dropped",
                "obs_deferred",
            )
        }
    )
    pose = np.asarray(res.out.pose)
    ref = seq.reference
    err = np.where(ref.pose_mask, np.linalg.norm(pose[:, :2] - ref.pose[:, :2], axis=1), np.nan)
    herr = np.degrees(np.abs((pose[:, 2] - ref.pose[:, 2] + np.pi) % (2 * np.pi) - np.pi))
    for th in (1, 3, 5, 10):
        k = np.nonzero(err > th)[0]
        print(f"first step with pose error > {th} m: {k[0] if k.size else None}")
    dec, slot = np.asarray(res.out.decision), np.asarray(res.out.slot)
    nis = np.asarray(res.out.nis)
    mask = seq.steps.z_mask
    label: dict = {}
    T = dec.shape[0]
    dup = np.zeros(T, int)
    wrong = np.zeros(T, int)
    for k in range(T):
        for m in np.nonzero(mask[k])[0]:
            tid, dk, sl = int(ids[k, m]), int(dec[k, m]), int(slot[k, m])
            if dk == NEW:
                if tid in label.values():
                    dup[k] += 1
                label[sl] = tid
            elif dk == UPDATE and label.get(sl) != tid:
                wrong[k] += 1
            if args.detail and args.detail[0] <= k < args.detail[1]:
                print(
                    f"  step {k} obs {m} tid {tid} dec {dk} slot {sl} (lab {label.get(sl)}) nis {nis[k, m]:.2f} "
                    f"err {err[k]:.2f} m head {herr[k]:.2f} deg pose_std {np.sqrt(np.diagonal(np.asarray(res.out.pose_cov)[k]))}"
                )
    names = {UPDATE: "upd", NEW: "new", AMBIGUOUS: "amb", DROPPED: "drop", DEFERRED: "defer"}
    print(
        "window | err mean/max [m] | head max [deg] | " + " ".join(names.values()) + " | dup | wrong upd | nis med/max"
    )
    for a in range(0, T, args.window):
        b = min(T, a + args.window)
        d = dec[a:b][mask[a:b]]
        n = nis[a:b][mask[a:b] & (dec[a:b] == UPDATE)]
        print(
            f"{a:5d}-{b:5d} | {np.nanmean(err[a:b]):6.2f} {np.nanmax(err[a:b]):6.2f} | {np.nanmax(herr[a:b]):6.2f} | "
            + " ".join(f"{int((d == c).sum()):4d}" for c in names)
            + f" | {dup[a:b].sum():3d} | {wrong[a:b].sum():3d} | "
            + (f"{np.median(n):.2f} {n.max():.1f}" if n.size else "-")
        )
    print(
        f"total duplicates {dup.sum()}, wrong updates {wrong.sum()}, distinct true ids mapped {len(set(label.values()))}"
    )
    np.savez(
        "/tmp/vpn_diag.npz", err=err, herr=herr, dec=dec, slot=slot, nis=nis, ids=ids, mask=mask, dup=dup, wrong=wrong
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())

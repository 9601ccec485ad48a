"""Victoria Park without association: nearest neighbour against JCBB (issue 26 §3).

Runs the filter of ``--config`` (optionally a trained ``--checkpoint``) on
``victoria_park/noassoc`` once per association mode and scores each observation's decision
against the true landmark ids, which ``victoriaPark-full.g2o`` carries for the same
observations (matched per step by the measurement itself: the two files list a step's
observations in different orders).

* A filter landmark's identity is the true id of the observation that created it.
* **Precision**: the updates whose landmark has the observation's true id, over all updates.
* **Recall**: those correct updates over the observations whose true landmark was already
  mapped at the time (some filter landmark had its id), i.e. that could have been paired right.

Also the batch-reference metrics of ``summary.json`` (pose RMSE, landmarks within 5 m,
spurious ones) and the cost per frame: the forward run's wall time (one run after the
compile; the machine's load inflates it) over the frames with observations, and with
``--nodes`` the JCBB search iterations per frame from the NumPy reference (the same search).

    python scripts/bench/jcbb_bench.py --config configs/victoria_park.yaml [--checkpoint CK] \
        [--set KEY=VALUE ...] [--out results/victoria_park_jcbb.md]
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np


def true_ids(noassoc_steps, full_steps) -> np.ndarray:
    """(T, M) true landmark id of every noassoc observation (-1: padding), matched per step to
    the full file's observation with the same measurement (raises if one has no match)."""
    T, M = noassoc_steps.z_mask.shape
    ids = -np.ones((T, M), np.int64)
    for k in np.nonzero(noassoc_steps.z_mask.any(axis=1))[0]:
        cols = np.nonzero(full_steps.z_mask[k])[0]
        used = set()
        for m in np.nonzero(noassoc_steps.z_mask[k])[0]:
            d = np.abs(full_steps.z[k, cols] - noassoc_steps.z[k, m]).max(axis=1)
            order = [c for c in np.argsort(d) if c not in used]
            if not order or d[order[0]] > 1e-6:
                raise ValueError(f"step {k}: observation {m} of the noassoc file has no twin in the full file")
            used.add(order[0])
            ids[k, m] = full_steps.z_id[k, cols[order[0]]]
    return ids


def association_scores(decision, slot, mask, ids) -> dict:
    """Precision and recall of the updates (see the module docstring); decision, slot, mask,
    ids (T, M) in step order (observations in their order within a step)."""
    from dslam.filter.state import NEW, UPDATE

    label: dict = {}
    mapped: set = set()
    n_upd = correct = possible = 0
    for k, m in zip(*np.nonzero(mask)):
        tid, dk, s = int(ids[k, m]), int(decision[k, m]), int(slot[k, m])
        could = tid in mapped
        possible += could
        if dk == UPDATE:
            n_upd += 1
            correct += label.get(s) == tid
        elif dk == NEW:
            label[s] = tid
            mapped.add(tid)
    return {
        "updates": n_upd,
        "correct_updates": correct,
        "pairable_observations": possible,
        "precision": correct / n_upd if n_upd else None,
        "recall": correct / possible if possible else None,
        "filter_landmarks": len(label),
        "distinct_true_ids_mapped": len(mapped),
    }


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--config", default="configs/victoria_park.yaml")
    ap.add_argument("--checkpoint", default=None)
    ap.add_argument("--set", dest="overrides", action="append", default=[])
    ap.add_argument(
        "--modes",
        nargs="+",
        default=["nn", "jcbb"],
        help="association modes on victoria_park/noassoc (known: on victoria_park/full, the baseline)",
    )
    ap.add_argument("--nodes", action="store_true", help="count JCBB's search iterations per frame (NumPy, slow)")
    ap.add_argument("--out", default="results/victoria_park_jcbb.md", help="the report (.md; the JSON beside it)")
    ap.add_argument("--repeats", type=int, default=7, help="timed runs per mode after compiling (median)")
    from dslam.experiments.cpus import add_cpus_argument, pin_from_arg

    add_cpus_argument(ap)
    args = ap.parse_args(argv)
    cpus = pin_from_arg(args.cpus)  # before JAX starts (one XLA thread, as the dslam command and bench.py)

    from dslam.config import load_config
    from dslam.experiments.run import enable_x64_if_needed, execute, load_data, summarize
    from dslam.filter.build import build_model
    from dslam.io import command_line, write_report

    rows = {}
    calibration = None
    for mode in args.modes:
        cfg = load_config(args.config, list(args.overrides) + [f"assoc.mode={mode}"])
        enable_x64_if_needed(cfg)
        if args.checkpoint:  # as dslam eval: the checkpoint's calibration (if any) read into the data
            from dslam.learn.evaluation import calibrated_config
            from dslam.learn.train import eval_model

            model, header, _ = eval_model(cfg, args.checkpoint)
            cfg = calibrated_config(cfg, header, print)
            calibration = header.get("calibration")
        else:
            model = build_model(cfg)
        full = load_data(cfg, "victoria_park/full")
        # "known": the baseline with the full file's ids (the same observations, associated)
        seq = full if mode == "known" else load_data(cfg, "victoria_park/noassoc")
        ids = true_ids(seq.steps, full.steps)
        print(f"[jcbb_bench] {mode}: running ...", flush=True)
        t0 = time.perf_counter()
        result, runtime_s, compile_s = execute(cfg, seq, model=model, repeats=args.repeats)
        summary = summarize(seq, result, runtime_s, compile_s, assoc_mode=mode)
        dec, slot = np.asarray(result.out.decision), np.asarray(result.out.slot)
        frames = int(seq.steps.z_mask.any(axis=1).sum())
        row = {
            "association": association_scores(dec, slot, seq.steps.z_mask, ids),
            "reference": {k: v for k, v in summary.items() if k.startswith("reference_")},
            "decisions": {k: summary.get(k) for k in ("obs_update", "obs_new", "obs_ambiguous", "obs_dropped")},
            "forward_s": runtime_s,
            "compile_s": compile_s,
            "frames": frames,
            "forward_per_frame_ms": 1e3 * runtime_s / frames,
            "wall_s": time.perf_counter() - t0,
        }
        if args.nodes and mode == "jcbb":
            from dslam.reference.models_np import meas_np_from_config, motion_np_from_config
            from dslam.reference.numpy_ekf import NumpyNoise, numpy_ekf_slam
            from dslam.filter.build import effective_defer_new

            a = cfg.assoc
            st = seq.steps if cfg.noise.use_stream_cov else seq.steps._replace(u_cov=None, z_cov=None)
            ref = numpy_ekf_slam(
                st,
                seq.pose0,
                NumpyNoise.from_params(model.noise),
                motion_np_from_config(cfg.motion),
                meas_np_from_config(cfg.sensor),
                cfg.filter.capacity,
                assoc_mode="jcbb",
                gate=a.gate,
                new_gate=a.new_gate,
                fej=cfg.filter.fej,
                iterations=cfg.filter.iterations,
                defer_new=effective_defer_new(a),
                gate_inflation=model.assoc.gate_inflation,
                iterate_when=cfg.filter.iterate_when,
                jcbb_candidates=a.jcbb_candidates,
                jcbb_max_nodes=a.jcbb_max_nodes,
            )
            n = ref["jcbb_nodes"][seq.steps.z_mask.any(axis=1)]
            row["jcbb_nodes_per_frame"] = {
                "mean": float(n.mean()),
                "max": int(n.max()),
                "at_limit": int((n >= a.jcbb_max_nodes).sum()),
            }
            row["numpy_decisions_equal"] = bool((ref["decision"] == dec).all())
        rows[mode] = row
        a, r = row["association"], row["reference"]
        print(
            f"[jcbb_bench] {mode}: precision {a['precision']}, recall {a['recall']}, pose RMSE "
            f"{r.get('reference_pose_rmse_m')} m, within 5 m {r.get('reference_landmarks_within_m')}, spurious "
            f"{r.get('reference_landmarks_spurious')}, {row['forward_per_frame_ms']:.3f} ms/frame",
            flush=True,
        )
    # what the machine was doing, measured, not assumed (an earlier version said "loaded" always)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else None
    note = "wall times" + (
        f", load average {load:.2f} (1 min) on {os.cpu_count()} CPUs when the runs ended" if load is not None else ""
    )
    out = {
        "command": command_line("python scripts/bench/jcbb_bench.py", argv),
        "repeats": args.repeats,
        "pinned_cpus": cpus,
        "config": args.config,
        "checkpoint": args.checkpoint,
        "calibration": calibration,
        "overrides": args.overrides,
        "modes": rows,
        "note": note,
        "load_average_1min": load,
    }
    json_path = write_report(args.out, report_lines(out), out)
    print(f"[jcbb_bench] wrote {args.out} and {json_path}")
    return 0


def _fmt(v, f="{:.3f}"):
    return "-" if v is None else f.format(v)


def report_lines(out) -> list:
    """The markdown table of :func:`main`'s results."""
    lines = [
        "# Victoria Park without association: nearest neighbour and JCBB",
        "",
        "Written by `scripts/bench/jcbb_bench.py` (docs/jcbb.md). Association scored against the true ids of the "
        "same observations in `victoriaPark-full.g2o`; pose and map against the batch reference "
        "(`batch_reference_*.csv`, not ground truth).",
        "",
        f"Command: `{out['command']}`",
        "",
    ]
    cal = out.get("calibration")
    if cal:
        lines += [
            f"The checkpoint's calibration was read into the data, as `dslam eval` does: odometry scale "
            f"{cal.get('odom_scale')} ({cal.get('method') or 'dslam calibrate'}).",
            "",
        ]
    lines += [
        "| mode | precision | recall | updates | pose RMSE vs ref [m] | ref landmarks within 5 m (of 151) "
        "| spurious | forward [ms/frame] |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for mode, r in out["modes"].items():
        a, ref = r["association"], r["reference"]
        lines.append(
            f"| {mode} | {_fmt(a['precision'])} | {_fmt(a['recall'])} | {a['updates']} "
            f"| {_fmt(ref.get('reference_pose_rmse_m'), '{:.2f}')} "
            f"| {_fmt(ref.get('reference_landmarks_within_m'), '{:d}')} "
            f"| {_fmt(ref.get('reference_landmarks_spurious'), '{:d}')} "
            f"| {r['forward_per_frame_ms']:.3f} |"
        )
    for mode, r in out["modes"].items():
        if "jcbb_nodes_per_frame" in r:
            n = r["jcbb_nodes_per_frame"]
            lines += [
                "",
                f"{mode}: search iterations per frame (NumPy reference, same search): mean {n['mean']:.1f}, "
                f"max {n['max']}, frames at the limit {n['at_limit']}; NumPy decisions equal the scan's: "
                f"{r['numpy_decisions_equal']}.",
            ]
    lines += [
        "",
        "Precision: correct updates / updates (a filter landmark's identity is the true id of the "
        "observation that created it). Recall: correct updates / observations whose true landmark "
        "was already mapped. Forward time: the median of "
        + str(out.get("repeats", 1))
        + " runs after compilation, over the frames with observations, "
        + out["note"]
        + ".",
    ]
    return lines


if __name__ == "__main__":
    sys.exit(main())

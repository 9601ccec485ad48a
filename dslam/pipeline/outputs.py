"""The files of a run: ``summary.json``, ``trajectory.npz``, ``trajectory.tum`` (and ``groundtruth.tum``),
``config.yaml``, ``map.png`` (and, for the car park, the thesis's table 5.2 beside ours)."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np

from dslam.config import config_hash, dump_config
from dslam.data.stream import Sequence
from dslam.filter.state import FilterResult
from dslam.io import publish_dir, staging_dir, write_json, write_npz, write_text, write_tum
from dslam.pipeline.plots import plot_map
from dslam.pipeline.summary import final_map
from dslam.pipeline.thesis_tables import match_to_original, table_5_2_markdown


#: The files a run folder's run owns: a rerun that does not write one of them removes the old one.
RUN_FILES = (
    "summary.json",
    "trajectory.npz",
    "trajectory.tum",
    "groundtruth.tum",
    "config.yaml",
    "map.png",
    "landmarks_thesis_order.csv",
    "table_5_2.md",
)


def write_outputs(
    out_dir, cfg, seq: Sequence, result: FilterResult, summary: dict, plots: bool = True, title: str = ""
) -> None:
    """Write summary.json, trajectory.npz, trajectory.tum (and groundtruth.tum where there is
    truth), config.yaml and map.png into ``out_dir``, as one set: all are written in a staging
    folder beside it, then moved in with summary.json last, and the files of :data:`RUN_FILES`
    this run does not write are removed (:func:`dslam.io.publish_dir`). A crash leaves the old
    set, or a set without summary.json, never a mixture (and a hidden ``.NAME.staging-*`` folder)."""
    stage = staging_dir(out_dir)
    try:
        _write_outputs_into(stage, cfg, seq, result, summary, plots, title)
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        raise
    publish_dir(stage, out_dir, RUN_FILES)


def _write_outputs_into(
    out_dir, cfg, seq: Sequence, result: FilterResult, summary: dict, plots: bool = True, title: str = ""
) -> None:
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    lms, lm_cov, ids = final_map(result)
    pose_cov = np.asarray(result.out.pose_cov, np.float64)
    arrays = dict(
        t=seq.steps.t,
        pose=np.asarray(result.out.pose, np.float64),
        pose_cov_diag=np.diagonal(pose_cov, axis1=1, axis2=2),
        pose_cov=pose_cov,
        landmarks=lms,
        landmark_ids=ids,
        landmark_cov=lm_cov,
        decision=np.asarray(result.out.decision),
        nis=np.asarray(result.out.nis),
        innov=np.asarray(result.out.innov),
        z_mask=seq.steps.z_mask,
    )
    if result.out.iterated is not None:
        arrays["iterated"] = np.asarray(result.out.iterated)
    if result.out.recovered is not None:  # (T,) 1 where the recovery ran (recover.enable)
        arrays["recovered"] = np.asarray(result.out.recovered)
    if seq.truth is not None:
        arrays.update(
            true_pose=seq.truth.pose,
            true_pose_mask=seq.truth.pose_mask,
            true_heading_mask=seq.truth.heading_mask,
            true_landmarks=seq.truth.landmarks,
            true_landmark_ids=seq.truth.landmark_ids,
        )
    write_npz(out_dir / "trajectory.npz", **arrays)
    write_tum(out_dir / "trajectory.tum", seq.steps.t, arrays["pose"])  # for evo and other tools
    if seq.truth is not None and np.asarray(seq.truth.pose_mask).any():  # the steps ATE is computed over
        write_tum(out_dir / "groundtruth.tum", seq.steps.t, seq.truth.pose, mask=seq.truth.pose_mask)
    summary = dict(summary, config_hash=config_hash(cfg), run_name=cfg.name)
    write_json(out_dir / "summary.json", summary)
    dump_config(cfg, out_dir / "config.yaml")
    if seq.name == "carpark":
        est, _ = match_to_original(lms)
        write_text(
            out_dir / "landmarks_thesis_order.csv",
            "beacon_row,x,y\n" + "".join(f"{i + 1},{x:.6f},{y:.6f}\n" for i, (x, y) in enumerate(est)),
        )
        ate_txt = (
            f"ATE against GPS: {summary['ate_rmse_m']:.3f} m RMSE (max {summary['ate_max_m']:.3f} m; "
            f"{summary['ate_aligned_rmse_m']:.3f} m after SE(2) alignment)."
            if summary.get("ate_rmse_m")
            else ""
        )
        write_text(
            out_dir / "table_5_2.md",
            table_5_2_markdown(
                lms,
                label=cfg.name,
                note=f"Run `{cfg.name}` (config hash {config_hash(cfg)}), {summary['steps']} steps. " + ate_txt,
            ),
        )
    if plots:
        t = seq.truth
        lm_true = None if t is None else t.landmarks
        rmse = summary.get("landmark_rmse_m")
        ate_ = summary.get("ate_rmse_m")
        rp, rm = summary.get("reference_pose_rmse_m"), summary.get("reference_map_rmse_m")
        sub = " ".join(
            x
            for x in [
                f"landmark RMSE {rmse:.3f} m" if rmse is not None else "",
                f"ATE {ate_:.3f} m" if ate_ is not None else "",
                f"vs reference: pose RMSE {rp:.2f} m" if rp is not None else "",
                f"map RMSE {rm:.2f} m" if rm is not None else "",
            ]
            if x
        )
        ref = seq.reference
        plot_map(
            out_dir / "map.png",
            arrays["pose"],
            lms,
            lm_cov,
            true_pose=None if t is None else t.pose,
            true_mask=None if t is None else t.pose_mask,
            lm_true=lm_true,
            reference_lm=seq.reference_landmarks,
            reference_pose=None if ref is None else ref.pose,
            reference_mask=None if ref is None else ref.pose_mask,
            title=(title or f"{cfg.name} on {seq.name}") + (f"  ({sub})" if sub else ""),
        )

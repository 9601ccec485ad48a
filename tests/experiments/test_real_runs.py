"""Whole-filter runs on the real datasets (skipped, with the reason, without DSLAM_DATA)."""

from pathlib import Path

import numpy as np
import pytest

from conftest import require_dataset
from dslam.config import load_config
from dslam.experiments.run import execute, final_map, load_data, summarize
from dslam.experiments.thesis_tables import ORIGINAL, match_to_original

pytestmark = pytest.mark.slow  # real-data full runs and committed-checkpoint reproductions


def _run(config, overrides=(), spec=None):
    cfg = load_config(config, list(overrides))
    seq = load_data(cfg, spec)
    res, rt, ct = execute(cfg, seq)
    return cfg, seq, res, summarize(seq, res, rt, ct, assoc_mode=cfg.assoc.mode)


def test_carpark_thesis_reproduction_maps_all_beacons():
    require_dataset("carpark")
    cfg, seq, res, s = _run("configs/carpark_thesis.yaml")
    lms, _, _ = final_map(res)
    est, rep = match_to_original(lms, radius=1.0)
    assert rep["matched"] == 15  # each beacon within 1 m
    assert s["landmark_rmse_m"] <= 0.20  # thesis 0.462, reference EKF 0.167
    assert s["landmarks_spurious"] <= 4
    assert np.all(np.linalg.norm(est - ORIGINAL, axis=1) < 1.0)
    assert s["ate_rmse_m"] is not None and s["ate_aligned_rmse_m"] <= s["ate_rmse_m"] + 1e-12


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_carpark_runs_in_both_precisions(dtype):
    require_dataset("carpark")
    _, _, res, s = _run("configs/carpark_thesis.yaml", [f"filter.dtype={dtype}"])
    assert np.isfinite(np.asarray(res.out.pose)).all() and np.isfinite(np.asarray(res.final.cov)).all()
    assert s["landmarks_matched"] == 15


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_victoria_park_full_graph_completes(dtype):
    require_dataset("victoria_park")
    cfg, seq, res, s = _run("configs/victoria_park.yaml", [f"filter.dtype={dtype}"])
    assert s["steps"] == 6968
    assert np.isfinite(np.asarray(res.out.pose)).all() and np.isfinite(np.asarray(res.final.cov)).all()
    assert s["landmarks_estimated"] == 151 and s["obs_dropped"] == 0
    assert cfg.filter.capacity >= 160
    if seq.reference is not None:  # scored against the batch reference, by landmark id
        assert s["reference_map_pairing"] == "landmark id" and s["reference_landmarks_matched"] == 151
        assert s["reference_pose_n"] == 6968 and s["landmark_rmse_m"] is None and s["ate_rmse_m"] is None
        if dtype == "float64":  # the measurement of this config (14.6 m, 67 m, 24 m)
            assert 14.0 < s["reference_pose_rmse_m"] < 15.2 and 60 < s["reference_pose_max_m"] < 75
            assert 23.0 < s["reference_map_rmse_m"] < 25.5
    else:
        assert s["reference_status"].startswith("no reference") and "reference_pose_rmse_m" not in s


def test_victoria_park_noassoc_nearest_neighbour_runs():
    require_dataset("victoria_park")
    _, _, res, s = _run(
        "configs/victoria_park.yaml", ["assoc.mode=nn", "data.max_time_s=1500"], spec="victoria_park/noassoc"
    )
    assert np.isfinite(np.asarray(res.out.pose)).all()
    assert s["obs_update"] > 0 and s["obs_new"] > 0
    if "reference_map_pairing" in s:  # no ids: the map is matched one-to-one to the reference
        assert s["reference_map_pairing"] == "one-to-one matching within 5 m" and s["reference_pose_n"] == 1500


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_utias_robot_runs_with_ground_truth(dtype):
    require_dataset("utias")
    _, seq, res, s = _run(
        "configs/utias.yaml", [f"filter.dtype={dtype}", "data.max_time_s=400"], spec="utias/MRCLAM_Dataset1/Robot3"
    )
    assert np.isfinite(np.asarray(res.out.pose)).all()
    assert s["ate_rmse_m"] < 1.0 and s["landmarks_matched"] >= 8


#: (config, spec, committed summary.json) of the committed trained models
COMMITTED = [
    ("configs/carpark_learned.yaml", "carpark", "results/carpark_learned/eval_carpark/summary.json"),
    ("configs/carpark_map.yaml", "carpark", "results/carpark_map/eval_carpark/summary.json"),
    (
        "configs/utias_learned.yaml",
        "utias/MRCLAM_Dataset1/Robot5",
        "results/utias_learned/eval_utias_MRCLAM_Dataset1_Robot5/summary.json",
    ),
    (
        "configs/victoria_park_learned.yaml",
        "victoria_park/full",
        "results/victoria_park_learned/eval_victoria_park_full/summary.json",
    ),
]


def _eval_committed(config, spec, summary, out_dir, *overrides):
    """(committed summary.json, summary of ``dslam eval`` of that model now, with ``overrides``)."""
    import json
    from pathlib import Path

    from dslam.learn.train import evaluate

    # Victoria Park's committed numbers are against the batch reference: its CSVs must be there too
    require_dataset("victoria_park_reference" if spec.startswith("victoria_park/") else spec.split("/")[0])
    cfg = load_config(config, ["output.plots=false", *overrides])
    got = evaluate(
        cfg, str(Path(summary).parents[1] / "checkpoint.eqx"), spec=spec, out_dir=out_dir, log=lambda m: None
    )
    return json.loads(Path(summary).read_text()), got


@pytest.mark.parametrize("config, spec, summary", COMMITTED)
def test_committed_checkpoints_reproduce_their_reported_numbers(config, spec, summary, tmp_path):
    """`dslam eval` of the committed config + checkpoint gives the committed summary.json
    (the numbers the README, results/ and scripts/studies/targets.py report): every number but the
    timings to 1e-6 relative, NEES / NIS means to 1e-5 (measured: equal to the last bit on the
    machine that wrote them; the margin is for another CPU's rounding through a long filter run),
    every count and in/outside flag exactly, a missing value still missing, and the learned
    parameters of the checkpoint (the one the summary was written from)."""
    want, got = _eval_committed(config, spec, summary, tmp_path)
    timings = {"runtime_s", "compile_s", "steps_per_s"}
    checked = 0
    for k, v in want.items():
        if k in timings or isinstance(v, (str, dict)):
            continue
        assert k in got, k
        if v is None:
            assert got[k] is None, (k, got[k])
        elif isinstance(v, bool) or isinstance(v, int):
            assert got[k] == v, (k, got[k], v)
        else:
            rel = 1e-5 if k.startswith(("nees", "nis")) else 1e-6
            assert got[k] == pytest.approx(v, rel=rel, abs=1e-12), (k, got[k], v)
        checked += 1
    assert checked >= 25 and {"nees_mean", "nees_inside", "landmarks_matched", "ate_rmse_m"} <= set(want)
    np.testing.assert_allclose(_leaves(got["learned"]), _leaves(want["learned"]), rtol=1e-9)


def _leaves(tree) -> np.ndarray:
    """Every number in a nested dict / list (jax's leaf order: sorted keys), as one float64 vector."""
    import jax

    return np.asarray(
        [float(x) for x in jax.tree_util.tree_leaves(tree) if isinstance(x, (int, float)) and not isinstance(x, bool)],
        np.float64,
    )


@pytest.mark.parametrize("config, spec, summary", COMMITTED)
def test_committed_checkpoints_run_in_float32(config, spec, summary, tmp_path):
    """The trained models (trained in float64) also run in float32: no NaN/inf anywhere in
    the trajectory, the same landmarks matched and the ATE within 1 cm of the float64 one."""
    want, got = _eval_committed(config, spec, summary, tmp_path, "filter.dtype=float32")
    tr = np.load(tmp_path / "trajectory.npz")
    for k in ("pose", "pose_cov", "landmarks", "landmark_cov"):
        assert np.isfinite(tr[k]).all(), k
    assert got["landmarks_matched"] == want["landmarks_matched"]
    assert got.get("reference_landmarks_matched") == want.get("reference_landmarks_matched")
    keys = [
        k
        for k in ("ate_rmse_m", "ate_aligned_rmse_m", "reference_pose_rmse_m", "reference_map_rmse_m")
        if want.get(k) is not None
    ]
    assert keys
    for k in keys:
        assert abs(got[k] - want[k]) < 0.01, (k, got[k], want[k])


def _robot4_in_another_folder(tmp_path, monkeypatch, folder: str, robot: int, write=None) -> None:
    """Dataset1 robot 4 as ``utias/<folder>/Robot<robot>`` under a temporary data root: the
    robot files written by ``write(src, dst)`` (default: symlinks), Barcodes and landmarks
    linked. Evaluates the committed UTIAS model through the CLI on it (300 s) and asserts
    exactly the numbers of Dataset1 robot 4."""
    import json

    from dslam.cli import main
    from dslam.learn.train import evaluate

    root = require_dataset("utias")
    src = root / "utias" / "MRCLAM_Dataset1"
    dst = tmp_path / "data" / "utias" / folder
    dst.mkdir(parents=True)
    for f in ("Barcodes.dat", "Landmark_Groundtruth.dat"):
        (dst / f).symlink_to(src / f)
    for k in ("Odometry", "Measurement", "Groundtruth"):
        a, b = src / f"Robot4_{k}.dat", dst / f"Robot{robot}_{k}.dat"
        b.symlink_to(a) if write is None else write(a, b)
    sets = ["data.max_time_s=300", "output.plots=false"]
    want = evaluate(
        load_config("configs/utias_learned.yaml", sets),
        "results/utias_learned/checkpoint.eqx",
        spec="utias/MRCLAM_Dataset1/Robot4",
        out_dir=tmp_path / "d1",
        log=lambda m: None,
    )
    monkeypatch.setenv("DSLAM_DATA", str(tmp_path / "data"))
    argv = [
        "eval",
        "--config",
        "configs/utias_learned.yaml",
        "--checkpoint",
        "results/utias_learned/checkpoint.eqx",
        "--data",
        f"utias/{folder}/Robot{robot}",
        "--out",
        str(tmp_path / "d2"),
    ]
    assert main(argv + [x for s in sets for x in ("--set", s)]) == 0
    got = json.loads((tmp_path / "d2" / "summary.json").read_text())
    assert got["dataset"] == f"utias/{folder}/Robot{robot}"
    assert want["landmarks_matched"] >= 8
    for k in ("ate_rmse_m", "ate_aligned_rmse_m", "landmark_rmse_m", "nees_mean"):
        assert got[k] == pytest.approx(want[k], rel=1e-9), k
    for k in ("landmarks_matched", "obs_update", "steps"):
        assert got[k] == want[k], k


def test_learned_utias_eval_runs_unchanged_on_another_mrclam_dataset(tmp_path, monkeypatch):
    """The committed UTIAS model evaluates on any ``MRCLAM_DatasetK`` folder: robot 4 of
    Dataset1, linked as ``MRCLAM_Dataset4/Robot2``, gives exactly the Dataset1 numbers
    through the CLI (the landmark metric matches by position, so Dataset1's swapped
    landmark subjects do not enter it)."""
    _robot4_in_another_folder(tmp_path, monkeypatch, "MRCLAM_Dataset4", 2)


def _write_raw(src: Path, dst: Path, t_end: float = 305.0, t0: float = 1248272272.839) -> None:
    """A resampled MRCLAM robot file written back as the publisher's raw file: absolute
    times (``t0`` + t, milliseconds printed), rows up to ``t_end`` s. Odometry and ground
    truth rows are rebuilt at 0.02 i (their printed column is coarse after 1000 s)."""
    lines = [ln for ln in src.read_text().splitlines() if ln.strip() and not ln.lstrip().startswith("#")]
    out = ["# Time [s]    raw-format copy written by a test"]
    for i, ln in enumerate(lines):
        f = ln.split()
        t = float(f[0]) if "Measurement" in src.name else 0.02 * i
        if t > t_end:
            break
        out.append(" ".join([f"{t0 + t:.3f}"] + f[1:]))
    dst.write_text("\n".join(out) + "\n")


def test_learned_utias_eval_runs_on_the_publishers_raw_files(tmp_path, monkeypatch):
    """A user's ``MRCLAM_DatasetK`` folder as the publisher distributes it (absolute Unix
    times): Dataset1 robot 4 written back in that form evaluates, through the CLI, to
    exactly the numbers of the resampled files."""
    _robot4_in_another_folder(tmp_path, monkeypatch, "MRCLAM_Dataset2", 1, write=_write_raw)


def _moved(src: Path, dst: Path, alpha: float, shift, cols: tuple) -> None:
    """``src`` with the world-frame (x, y) in ``cols`` turned by ``alpha`` and shifted by ``shift``
    (and, for a ground-truth file, the heading in column 3 turned too), comments kept."""
    c, s = np.cos(alpha), np.sin(alpha)
    out = []
    for ln in src.read_text().splitlines():
        if not ln.strip() or ln.lstrip().startswith("#"):
            out.append(ln)
            continue
        f = ln.split()
        x, y = float(f[cols[0]]), float(f[cols[1]])
        f[cols[0]], f[cols[1]] = f"{c * x - s * y + shift[0]:.10f}", f"{s * x + c * y + shift[1]:.10f}"
        if "Groundtruth" in src.name and "Landmark" not in src.name:
            f[3] = f"{np.arctan2(np.sin(float(f[3]) + alpha), np.cos(float(f[3]) + alpha)):.10f}"
        out.append(" ".join(f))
    dst.write_text("\n".join(out) + "\n")


def test_learned_utias_eval_does_not_depend_on_the_world_frame(tmp_path, monkeypatch):
    """Another MRCLAM dataset has its own room frame. Dataset1 robot 4 with the Vicon frame turned
    by 2.5 rad and shifted by (-3, 4) m (ground truth and landmark truth; odometry and measurements
    are in the robot's frame) evaluates to the same errors: the learned model has no input that
    knows where the room's axes are. The NEES moves a little (under 0.2 %): the learned start
    covariance is diagonal in the world's x and y (about 4 and 8 mm), the one part that does.
    The copy is named Dataset7, so Dataset1's landmark-subject swap is not applied to it; the
    landmark metric matches by position, so that does not enter the comparison."""
    from dslam.learn.train import evaluate

    root = require_dataset("utias")
    src = root / "utias" / "MRCLAM_Dataset1"
    dst = tmp_path / "data" / "utias" / "MRCLAM_Dataset7"
    dst.mkdir(parents=True)
    (dst / "Barcodes.dat").symlink_to(src / "Barcodes.dat")
    for k in ("Odometry", "Measurement"):
        (dst / f"Robot4_{k}.dat").symlink_to(src / f"Robot4_{k}.dat")
    _moved(src / "Robot4_Groundtruth.dat", dst / "Robot4_Groundtruth.dat", 2.5, (-3.0, 4.0), (1, 2))
    _moved(src / "Landmark_Groundtruth.dat", dst / "Landmark_Groundtruth.dat", 2.5, (-3.0, 4.0), (1, 2))
    cfg = load_config("configs/utias_learned.yaml", ["data.max_time_s=300", "output.plots=false"])
    want = evaluate(
        cfg,
        "results/utias_learned/checkpoint.eqx",
        spec="utias/MRCLAM_Dataset1/Robot4",
        out_dir=tmp_path / "d1",
        log=lambda m: None,
    )
    monkeypatch.setenv("DSLAM_DATA", str(tmp_path / "data"))
    got = evaluate(
        cfg,
        "results/utias_learned/checkpoint.eqx",
        spec="utias/MRCLAM_Dataset7/Robot4",
        out_dir=tmp_path / "d2",
        log=lambda m: None,
    )
    assert want["landmarks_matched"] >= 8 and want["ate_rmse_m"] > 0.05
    for k in ("ate_rmse_m", "ate_aligned_rmse_m", "landmark_rmse_m", "landmark_aligned_rmse_m"):
        assert got[k] == pytest.approx(want[k], rel=1e-8), k
    assert got["nees_mean"] == pytest.approx(want["nees_mean"], rel=2e-3)
    for k in ("landmarks_matched", "landmarks_spurious", "obs_update", "obs_new", "obs_deferred", "steps"):
        assert got[k] == want[k], k

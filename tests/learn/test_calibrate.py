"""``dslam calibrate`` (issue 25 §1): truth-free loading, the robust score, bad logs, and a gross
calibration error recovered on a short cut of Dataset1 robot 4 (the selection robot).

The full check on whole logs of Dataset1, 6 and 7 is ``scripts/studies/utias_calibrate_check.py``
(docs/calibration.md); the slow test here runs one of its Dataset1 cases."""

from __future__ import annotations

import json

import pytest

from conftest import require_dataset

CONFIG = "configs/utias_learned.yaml"
CKPT = "results/utias_learned/checkpoint.eqx"


def _fake_out(decision, nll, nis):
    from dslam.filter.state import StepOutputs
    import jax.numpy as jnp

    d = jnp.asarray(decision, jnp.int32)[None]
    z = jnp.zeros(d.shape, jnp.float64)
    return StepOutputs(
        pose=None,
        pose_cov=None,
        innov=None,
        nis=jnp.asarray(nis, jnp.float64)[None] + z,
        innov_nll=jnp.asarray(nll, jnp.float64)[None] + z,
        decision=d,
        slot=None,
        cov=None,
    )


def test_robust_score_charges_unused_observations():
    """A run that rejects most observations scores worse than one that uses them, even though its
    few updates have smaller innovations (the plain innovation NLL would prefer it)."""
    import jax

    jax.config.update("jax_enable_x64", True)
    from dslam.filter.state import NEW, REJECTED, UPDATE
    from dslam.learn.calibrate import robust_score

    good = _fake_out([UPDATE] * 4 + [NEW], [-3.0] * 4 + [0.0], [2.0] * 4 + [0.0])
    bad = _fake_out([UPDATE, REJECTED, REJECTED, REJECTED, NEW], [-4.0, 0, 0, 0, 0], [0.5, 0, 0, 0, 0])
    s_good, nll_good, f_good = map(float, robust_score(good, 36.0))
    s_bad, nll_bad, f_bad = map(float, robust_score(bad, 36.0))
    assert nll_bad < nll_good and s_bad > s_good
    assert f_good == 0.0 and f_bad == pytest.approx(0.75)
    # every update at -3 (0.5 nis = 1): the charge of an unused one is 0.5 gate + (-3 - 1)
    assert s_good == pytest.approx(-3.0)
    assert s_bad == pytest.approx((-4.0 + 3 * (18.0 + (-4.0 - 0.25))) / 4)


class _FakeScores:
    """A stand-in for the batched filter run: an analytic score of (m_v, m_w, shift) points."""

    def __init__(self, f):
        self.f, self.points = f, 0

    def scores(self, pts):
        import numpy as np

        self.points += len(pts)
        v = np.array([self.f(*p) for p in pts])
        return np.stack([v, v, 0 * v], 1)


def test_search_follows_a_gain_biased_by_a_wrong_shift():
    """The coupling that made the turn-rate gain miss (a late command fits best with a smaller gain):
    at shift 0 the best m_w is x1.55 * 0.72, at the true shift -0.46 s it is x1.55. The profile over
    the shift and the diagonal pattern search find (0.72, 1.55, -0.46 s) within their last step;
    a search that fixed the gains at shift 0 and then searched the shift near them does not."""
    import numpy as np

    from dslam.learn.calibrate import search

    def f(mv, mw, d):
        att = np.exp(-(((d + 0.46) / 0.8) ** 2))  # 0.72 at d = 0
        return 20 * np.log(mv / 0.72) ** 2 + 20 * (np.log(mw) - np.log(1.55 * att)) ** 2 + 2 * (d + 0.46) ** 2

    fake = _FakeScores(f)
    found = search(fake, fake, log=lambda m: None)
    mv, mw, d = found["best"]
    assert abs(mv / 0.72 - 1) < 0.015 and abs(mw / 1.55 - 1) < 0.015 and abs(d + 0.46) < 0.021
    assert found["best_score"][0] == pytest.approx(f(mv, mw, d))
    assert [st["name"].split(" ")[0] for st in found["stages"]][:2] == ["coarse", "coarse"]
    # the stage order of the earlier search: gains at shift 0, then the shift with the 3 x 3 gain
    # neighbourhood of those gains: its best turn-rate gain is far off
    from dslam.learn.calibrate import GAIN_GRID, SHIFT_GRID

    g = [(a, c) for a in GAIN_GRID for c in GAIN_GRID]
    a0, c0 = min(g, key=lambda t: f(t[0], t[1], 0.0))
    step = GAIN_GRID[1] / GAIN_GRID[0]
    nb = [(a0 * x, c0 * y, dd) for dd in SHIFT_GRID for x in (1 / step, 1, step) for y in (1 / step, 1, step)]
    assert abs(min(nb, key=lambda t: f(*t))[1] / 1.55 - 1) > 0.05


def test_local_search_runs_until_the_centre_is_best():
    """The window's best (coarse stages) can lie several local steps from the whole log's best; the
    pattern search must walk there, not stop after a fixed few passes (with 4 passes a stage,
    as before, it stopped at m_w x1.22 here, still descending)."""
    import numpy as np

    from dslam.learn.calibrate import search

    coarse = _FakeScores(lambda mv, mw, d: 20 * np.log(mv) ** 2 + 20 * np.log(mw) ** 2 + 2 * d**2)
    target = 1.04**7  # 7 steps of the first local stage away from the coarse optimum
    fine = _FakeScores(lambda mv, mw, d: 20 * np.log(mv) ** 2 + 20 * np.log(mw / target) ** 2 + 2 * d**2)
    found = search(coarse, fine, log=lambda m: None)
    assert abs(found["best"][1] / target - 1) < 0.011
    names = [st["name"] for st in found["stages"]]
    assert sum(n.startswith("local (x1.04") for n in names) >= 8  # 7 moves, then the centre best


def test_truth_free_loading_reads_three_files(monkeypatch):
    """The calibration's data root holds only Barcodes, Odometry and Measurement: no truth at all."""
    root = require_dataset("utias")
    monkeypatch.setenv("DSLAM_DATA", str(root))
    from dslam.config import load_config
    from dslam.learn.calibrate import load_truth_free

    seq = load_truth_free(load_config(CONFIG, ["data.max_time_s=60"]), "utias/MRCLAM_Dataset1/Robot4")
    assert not seq.truth.pose_mask.any() and len(seq.truth.landmarks) == 0
    assert sorted(f.rsplit("/", 1)[1] for f in seq.meta["files"]) == [
        "Barcodes.dat",
        "Robot4_Measurement.dat",
        "Robot4_Odometry.dat",
    ]
    import os

    assert os.environ["DSLAM_DATA"] == str(root)  # restored


def _calibrate_robot4(out, max_time_s):
    """``dslam calibrate`` of the committed model on Dataset1 robot 4 cut at ``max_time_s``; the exit code."""
    from dslam.cli import main

    args = ["calibrate", "--config", CONFIG, "--checkpoint", CKPT, "--data", "utias/MRCLAM_Dataset1/Robot4"]
    return main(args + ["--set", f"data.max_time_s={max_time_s}", "--out", str(out)])


def test_calibrate_refuses_a_dataset_it_cannot_calibrate_and_names_the_alternative(tmp_path):
    """Not a UTIAS log: a DataError before anything is read; for Victoria Park it names the study
    that chooses an odometry scale without the reference."""
    from dslam.config import load_config
    from dslam.data.stream import DataError
    from dslam.learn.calibrate import calibrate

    cfg = load_config("configs/victoria_park_learned.yaml")
    with pytest.raises(DataError, match="supports UTIAS MRCLAM logs.*victoria_park_scale_select"):
        calibrate(cfg, tmp_path / "missing.eqx", "victoria_park/full", tmp_path / "out", log=lambda m: None)
    with pytest.raises(DataError, match=r"supports UTIAS MRCLAM logs \(utias/MRCLAM_DatasetK/RobotN\), got 'carpark'$"):
        calibrate(cfg, tmp_path / "missing.eqx", "carpark", tmp_path / "out", log=lambda m: None)
    assert not (tmp_path / "out").exists()


def test_calibrate_refuses_a_short_log(tmp_path, monkeypatch, capsys):
    root = require_dataset("utias")
    monkeypatch.setenv("DSLAM_DATA", str(root))
    out = tmp_path / "cal"
    rc = _calibrate_robot4(out, max_time_s=20)
    assert rc == 2
    assert "calibration needs at least 60 s" in capsys.readouterr().err
    assert not (out / "checkpoint.eqx").exists()


def test_calibrate_refuses_a_log_without_sightings(tmp_path, monkeypatch, capsys):
    """A robot whose measurement file has no landmark barcodes: exit 2, no checkpoint."""
    root = require_dataset("utias")
    src = root / "utias" / "MRCLAM_Dataset1"
    dst = tmp_path / "data" / "utias" / "MRCLAM_Dataset1"
    dst.mkdir(parents=True)
    for f in ("Barcodes.dat", "Robot4_Odometry.dat"):
        (dst / f).symlink_to(src / f)
    (dst / "Robot4_Measurement.dat").write_text("# no sightings\n10.0 5 1.0 0.0\n")  # a robot's barcode only
    monkeypatch.setenv("DSLAM_DATA", str(tmp_path / "data"))
    out = tmp_path / "cal"
    rc = _calibrate_robot4(out, max_time_s=200)
    assert rc == 2
    assert "0 landmark observations" in capsys.readouterr().err
    assert not (out / "checkpoint.eqx").exists()


@pytest.mark.slow  # a calibration search over 300 s of a real robot
def test_calibrate_recovers_a_gross_speed_gain_on_a_short_cut(tmp_path, monkeypatch):
    """Dataset1 robot 4 (the selection robot), first 300 s, speeds recorded x0.6: the search finds a
    speed-gain multiplier near 1/0.6 and the turn-rate gain near unchanged (within 8 %, the grid
    and a short log), with no truth file on disk; dslam eval loads the result with the same config."""
    root = require_dataset("utias")
    src = root / "utias" / "MRCLAM_Dataset1"
    dst = tmp_path / "data" / "utias" / "MRCLAM_Dataset1"
    dst.mkdir(parents=True)
    for f in ("Barcodes.dat", "Robot4_Odometry.dat", "Robot4_Measurement.dat"):
        (dst / f).symlink_to(src / f)
    monkeypatch.setenv("DSLAM_DATA", str(tmp_path / "data"))
    from dslam.cli import main

    out = tmp_path / "cal"
    sets = ["--set", "data.max_time_s=300", "--set", "data.odom_scale=[0.6,1.0]"]
    rc = main(
        [
            "calibrate",
            "--config",
            CONFIG,
            "--checkpoint",
            CKPT,
            "--data",
            "utias/MRCLAM_Dataset1/Robot4",
            "--out",
            str(out),
            "--refine-steps",
            "0",
        ]
        + sets
    )
    assert rc == 0
    rep = json.loads((out / "calibration.json").read_text())
    assert abs(rep["gain_multiplier"]["v"] * 0.6 - 1) < 0.08
    assert abs(rep["gain_multiplier"]["omega"] - 1) < 0.08
    assert rep["after"]["score"] < rep["before"]["score"]
    assert (out / "checkpoint.eqx").exists() and (out / "calibration.png").exists()
    rc = main(
        [
            "eval",
            "--config",
            CONFIG,
            "--checkpoint",
            str(out / "checkpoint.eqx"),
            "--data",
            "utias/MRCLAM_Dataset1/Robot4",
            "--out",
            str(tmp_path / "ev"),
            "--set",
            "output.plots=false",
        ]
        + sets
    )
    assert rc == 0
    s = json.loads((tmp_path / "ev" / "summary.json").read_text())
    assert s["ate_rmse_m"] is None and "absent" in s["trajectory_metrics"]  # no truth on disk here
    # the checkpoint keeps the model; the command scale is read from its header by dslam eval
    scale = rep["odom_scale"]
    assert s["landmark_rmse_m"] is None and s["learned"]["motion"]["v"]["gain"] * scale[0] == pytest.approx(
        rep["after"]["motion"]["v"]["gain"]
    )
    assert s["data_report"]["odometry_modified"]["scale"] == pytest.approx([0.6 * scale[0], scale[1]])


@pytest.mark.slow
def test_calibrate_check_dataset1_mixed_case(tmp_path, monkeypatch):
    """One case of docs/calibration.md on the whole log: Dataset1 robot 5, speeds x0.6 and turn rates
    x1.4 recorded 0.5 s late, against its unmodified calibration: gains within 5 %, shift within
    0.1 s, ATE within 25 % of the committed model's on the unmodified log."""
    root = require_dataset("utias")
    monkeypatch.setenv("DSLAM_DATA", str(root))
    from conftest import load_script

    chk = load_script("utias_calibrate_check")
    spec = "utias/MRCLAM_Dataset1/Robot5"
    base = chk.baseline(spec, tmp_path)
    res = [chk.run_case(spec, c, tmp_path, log=lambda m: None) for c in ("ref", "mixA")]
    (row,) = chk.verdict(res, {spec: base})
    assert row["pass_gain"] and row["pass_shift"] and row["pass_ate"], row

"""Rule 7 (scripts/studies/victoria_park_scale_select.py): an odometry scale chosen by the
innovation score on the training part, written into the checkpoint's header, and applied by
``dslam eval`` exactly as if the data had been read with it."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import load_script
from dslam.config import load_config

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tests" / "data"))
from test_data_victoria import full_lines, write  # noqa: E402

CONFIG = "configs/victoria_park_learned.yaml"


def test_choose_takes_the_lowest_training_score_and_breaks_a_tie_towards_unity():
    sel = load_script("victoria_park_scale_select")
    rows = [
        {"s_t": 1.0, "s_r": 1.0, "train_score": -1.0, "val_score": 0.0},
        {"s_t": 1.0, "s_r": 1.05, "train_score": -2.0, "val_score": 5.0},
        {"s_t": 0.98, "s_r": 1.02, "train_score": -2.0, "val_score": 5.0},
        {"s_t": 1.0, "s_r": 1.02, "train_score": -1.5, "val_score": -9.0},
    ]
    # the validation score does not enter the choice; of the two equal lowest, the nearer to (1, 1)
    assert sel.choose(rows) is rows[2]
    # the committed grid is the rule's: 9 x 21 points, steps of 0.005
    assert len(sel.GRID_T) == 9 and len(sel.GRID_R) == 21
    assert sel.GRID_T[0] == 0.98 and sel.GRID_T[-1] == 1.02 and sel.GRID_R[0] == 0.97 and sel.GRID_R[-1] == 1.07


def test_the_committed_choices_follow_rules_7_and_8():
    """results/victoria_park_scale.json: the winner is the lowest training score of its rows, adopted
    only because its validation score beats the unscaled model's, and Rule 7's checkpoint holds that
    scale in its header. results/victoria_park_rule8.json: the lower validation score wins, and the
    learned config and checkpoint are that model (the scale applied once: by the config for B3s,
    by the header for Rule 7's checkpoint)."""
    from dslam.learn.checkpoint import read_header

    sel = load_script("victoria_park_scale_select")
    data = json.loads((ROOT / "results/victoria_park_scale.json").read_text())
    rows = data["rows"]
    assert len(rows) == len(sel.GRID_T) * len(sel.GRID_R)
    win = sel.choose(rows)
    assert (win["s_t"], win["s_r"]) == (data["winner"]["s_t"], data["winner"]["s_r"])
    base = next(r for r in rows if (r["s_t"], r["s_r"]) == (1.0, 1.0))
    assert data["adopted"] == (win["val_score"] < base["val_score"]) and data["applied"]
    rule7 = ROOT / "results/victoria_park_variants/B3_rule7/checkpoint.eqx"
    assert read_header(rule7)[0]["calibration"]["odom_scale"] == [win["s_t"], win["s_r"]]

    r8 = json.loads((ROOT / "results/victoria_park_rule8.json").read_text())
    shipped, cand = r8["rows"]
    chosen = cand if cand["rule2"] < shipped["rule2"] else shipped
    assert r8["winner"] == chosen["label"]
    learned = ROOT / "results/victoria_park_learned/checkpoint.eqx"
    cfg = load_config(CONFIG)
    assert (ROOT / chosen["checkpoint"]).read_bytes() == learned.read_bytes()
    if chosen is cand:
        assert list(cfg.data.odom_scale) == [win["s_t"], win["s_r"]]
        assert read_header(learned)[0].get("calibration") is None
    else:
        assert list(cfg.data.odom_scale) == [1.0, 1.0]


@pytest.mark.slow  # trains the learned config, shrunk, for 2 epochs (10-25 s cold)
def test_a_calibrated_header_is_read_into_the_data_like_the_option(tmp_data_root, tmp_path):
    """A checkpoint whose header holds calibration.odom_scale gives, under ``dslam eval``, the run of
    the plain checkpoint on data read with that data.odom_scale; and the study writes such a header."""
    from dslam.learn import checkpoint as ckpt
    from dslam.learn.evaluation import evaluate
    from dslam.learn.train import train

    write(tmp_data_root, "victoriaPark-full.g2o", full_lines())
    shrink = ["filter.capacity=4", "train.window=2", "train.epochs=2", "output.plots=false"]
    shrink += ["train.train_fraction=0.5", "train.val_fraction=0.5", "data.odom_scale=[1.0,1.0]"]
    cfg = load_config(CONFIG, shrink)
    train(cfg, out_dir=tmp_path / "a", log=lambda m: None)
    plain = tmp_path / "a" / "checkpoint.eqx"
    header, model, _ = ckpt.load_model(plain)
    head = {k: v for k, v in header.items() if k not in ("format", "has_opt_state", "has_key")}
    head["calibration"] = {"odom_scale": [1.0, 1.5], "data": "victoria_park/full", "method": "a test"}
    cal = tmp_path / "cal.eqx"
    ckpt.save(cal, head, model)

    logs = []
    a = evaluate(cfg, cal, "victoria_park/full", out_dir=tmp_path / "ea", log=logs.append)
    b = evaluate(
        load_config(CONFIG, shrink + ["data.odom_scale=[1.0,1.5]"]),
        plain,
        "victoria_park/full",
        out_dir=tmp_path / "eb",
        log=lambda m: None,
    )
    c = evaluate(cfg, plain, "victoria_park/full", out_dir=tmp_path / "ec", log=lambda m: None)
    pa, pb, pc = (np.load(tmp_path / d / "trajectory.npz")["pose"] for d in ("ea", "eb", "ec"))
    np.testing.assert_array_equal(pa, pb)
    assert np.abs(pa - pc).max() > 1e-3  # the scale acted
    assert any("calibrated by a test" in m and "x1.5000" in m for m in logs)
    assert a["steps"] == b["steps"] == c["steps"]

    # config.yaml is the config as asked: rerunning with it does not apply the scale twice
    from dslam.config import load_config as reload

    again = evaluate(reload(str(tmp_path / "ea" / "config.yaml")), cal, "victoria_park/full", out_dir=tmp_path / "ed")
    np.testing.assert_array_equal(np.load(tmp_path / "ed" / "trajectory.npz")["pose"], pa)
    assert again["checkpoint"]["calibration"]["odom_scale"] == [1.0, 1.5]
    assert c["checkpoint"]["calibration"] is None

    # the study on this graph (a two-point grid): its rows, and no checkpoint unless adopted
    sel = load_script("victoria_park_scale_select")
    out = tmp_path / "scale.md"
    learned = tmp_path / "learned.eqx"
    sel.main(["--base", str(plain), "--learned", str(learned), "--apply", "--out", str(out), "--grid", "1.0;1.0,1.5"])
    data = json.loads(out.with_suffix(".json").read_text())
    assert len(data["rows"]) == 2 and out.is_file()
    assert data["applied"] == learned.exists() == data["adopted"]
    # what --apply writes for an adopted winner: the base's weights, the winner in the header
    win, unscaled = {"s_t": 1.0, "s_r": 1.5, "train_score": -2.0, "val_score": -3.0}, data["rows"][0]
    sel.write_calibrated(plain, learned, win, unscaled)
    h, m, _ = ckpt.load_model(learned)
    assert h["calibration"]["odom_scale"] == [1.0, 1.5] and h["calibration"]["from_checkpoint"] == str(plain)
    assert h["calibration"]["val_score_before"] == unscaled["val_score"]
    import equinox as eqx
    import jax

    same = jax.tree_util.tree_map(
        lambda a, b: bool(np.array_equal(a, b)), eqx.filter(m, eqx.is_array), eqx.filter(model, eqx.is_array)
    )
    assert all(jax.tree_util.tree_leaves(same))
    # a base that already carries a calibration is refused (it would be applied twice)
    with pytest.raises(SystemExit, match="already carries a calibration"):
        sel.main(["--base", str(learned), "--out", str(tmp_path / "x.md"), "--grid", "1.0;1.0"])

"""Tests of the thesis ANN baseline (dslam/learn/thesis_ann.py, scripts/thesis_ann.py)."""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from conftest import load_script
from dslam.learn import thesis_ann as ta

REPO = Path(__file__).resolve().parents[2]

# Thesis Table 5.1 (true beacons), 5.2 (SLAM) and 5.3 (first ANN output), copied from
# shared/thesis/table_5_2_and_5_3.csv so the tests do not depend on that folder.
_TABLE = np.array(
    [
        [12.4595, -4.7855, 12.7469, -4.5523, 12.7458, -4.5565],
        [-3.6468, -2.1185, -3.4058, -2.4774, -3.4060, -2.4775],
        [2.8953, -4.0353, 3.1617, -4.1894, 3.1614, -4.1883],
        [2.8116, -14.2272, 3.4410, -14.3665, 3.4416, -14.3665],
        [1.9698, -23.4219, 2.6571, -23.5377, 2.6598, -23.5397],
        [-5.4175, -22.2045, -4.6989, -22.1780, -4.6974, -22.1774],
        [-4.6090, -14.1417, -3.8439, -14.1231, -3.8444, -14.1219],
        [-3.5045, -10.3083, -2.7557, -10.3124, -2.7562, -10.3115],
        [2.2772, 5.5880, 2.4300, 5.3932, 2.4301, 5.3934],
        [7.3714, 15.3067, 7.4179, 15.1981, 7.4178, 15.1993],
        [9.9489, 6.9239, 10.1005, 6.8314, 10.1020, 6.8306],
        [2.9600, 7.8134, 3.1211, 7.6474, 3.1220, 7.6476],
        [4.0361, 11.6744, 4.1137, 11.5021, 4.1140, 11.5027],
        [14.6249, 13.6736, 14.6718, 13.6532, 14.6719, 13.6533],
        [5.7161, 16.4315, 5.7266, 16.2963, 5.7253, 16.2987],
    ]
)
TRUE, SLAM, ANN = _TABLE[:, 0:2], _TABLE[:, 2:4], _TABLE[:, 4:6]


# Tests share a few fit configurations (shape, epochs) to limit recompilation.
SINGLE_EPOCHS = 3000


@pytest.fixture(scope="module")
def fitted():
    return ta.fit_thesis_ann(TRUE, SLAM, jax.random.PRNGKey(0), epochs=SINGLE_EPOCHS)


def test_network_has_30_sigmoid_hidden_units_and_linear_output(fitted):
    model, hist = fitted
    assert model.hidden == 30
    assert model.net.w1.shape == (30, 2) and model.net.b1.shape == (30,)
    assert model.net.w2.shape == (2, 30) and model.net.b2.shape == (2,)
    assert model.net.activation in ("tansig", "logsig")
    assert model.net.w1.dtype == jnp.float64
    assert hist.shape == (SINGLE_EPOCHS + 1,)  # epochs 0..3000 (goal not reached under msereg)
    assert np.all(np.isfinite(hist)) and hist[-1] < hist[0]
    # Sigmoid hidden units saturate: far outside the data the normalised output is bounded by
    # sum|w2| + |b2| (a ReLU or linear hidden layer would grow without bound).
    far = model.x_norm.apply(jnp.array([[1e6, -1e6]]))
    yn = model.net(far)[0]
    bound = jnp.sum(jnp.abs(model.net.w2), axis=1) + jnp.abs(model.net.b2)
    assert np.all(np.abs(np.asarray(yn)) <= np.asarray(bound) + 1e-9)
    # Linear output layer: the output is affine in the hidden activations.
    h = jnp.tanh(model.x_norm.apply(jnp.asarray(TRUE)) @ model.net.w1.T + model.net.b1)
    np.testing.assert_allclose(
        model.y_norm.reverse(h @ model.net.w2.T + model.net.b2), ta.predict(model, TRUE), atol=1e-12
    )


def test_mapminmax_round_trip_and_range():
    x = np.random.default_rng(0).normal(size=(12, 3)) * [1.0, 10.0, 0.01]
    x[:, 2] = 7.0  # a constant column passes through (gain 1)
    norm = ta.MapMinMax.fit(jnp.asarray(x))
    xn = np.asarray(norm.apply(jnp.asarray(x)))
    np.testing.assert_allclose(xn[:, :2].min(0), -1.0, atol=1e-12)
    np.testing.assert_allclose(xn[:, :2].max(0), 1.0, atol=1e-12)
    assert np.all(np.isfinite(xn))
    np.testing.assert_allclose(np.asarray(norm.reverse(jnp.asarray(xn))), x, atol=1e-12)


def test_matlab_rprop_steps():
    tx = ta.matlab_rprop(delta0=0.1)
    p = jnp.zeros(1)
    s = tx.init(p)
    got = []
    for g in [1.0, 1.0, 1.0, -1.0, 1.0]:
        u, s = tx.update(jnp.array([g]), s, p)
        got.append(float(u[0]))
    # MATLAB trainrp: delta ×1.2 on equal signs, ×0.5 on a flip, step = −delta·sign(g), no lag.
    np.testing.assert_allclose(got, [-0.1, -0.12, -0.144, 0.072, -0.036], atol=1e-12)


def test_fit_reaches_goal_on_linear_problem_and_stops_early():
    rng = np.random.default_rng(1)
    x = rng.uniform(-5, 5, size=(15, 2))
    y = x @ np.array([[1.0, 0.3], [-0.2, 0.8]]) + np.array([2.0, -1.0])
    goal = 1e-3
    model, hist = ta.fit_thesis_ann(x, y, jax.random.PRNGKey(3), epochs=SINGLE_EPOCHS, goal=goal, reg_ratio=1.0)
    assert hist[-1] <= goal < hist[:-1].min()  # stopped at the first epoch under the goal
    assert len(hist) < SINGLE_EPOCHS + 1
    mse = float(np.mean((np.asarray(ta.predict(model, x)) - y) ** 2))
    np.testing.assert_allclose(mse, hist[-1], rtol=1e-9)  # γ = 1: perf is the mse


def test_msereg_weights_regularisation(fitted):
    model, hist = fitted
    xn = model.x_norm.apply(jnp.asarray(TRUE))
    perf, mse = ta.msereg(model.net, xn, jnp.asarray(SLAM), model.y_norm, 0.9)
    leaves = [model.net.w1, model.net.b1, model.net.w2, model.net.b2]
    msw = sum(float(jnp.sum(w**2)) for w in leaves) / sum(w.size for w in leaves)
    np.testing.assert_allclose(float(perf), 0.9 * float(mse) + 0.1 * msw, rtol=1e-12)
    # The final network is the one after the last update, whose perf the history ends with.
    np.testing.assert_allclose(float(perf), hist[-1], rtol=1e-6)


def test_thesis_protocol_reproduces_the_slam_map():
    r = ta.thesis_protocol(TRUE, SLAM, jax.random.PRNGKey(0), n_seeds=2, epochs=20_000)
    thesis_row = r["rows"][1]
    assert thesis_row["in_sample"] and thesis_row["n_seeds"] == 2
    assert abs(r["raw"]["rmse"] - 0.462) < 5e-4
    assert abs(thesis_row["rmse"][0] - 0.462) < 0.02  # "corrected" map scores like SLAM
    assert np.all(r["dev_from_slam"] < 0.05)  # and lies within centimetres of it
    assert r["outputs"].shape == (2, 15, 2)
    assert r["rows"][2]["rmse"][0] < 0.1  # inverted, in-sample: interpolates its targets


def test_loo_never_sees_the_held_out_target():
    rng = np.random.default_rng(4)
    true = rng.uniform(-10, 10, size=(7, 2))
    slam = true + 0.3 + rng.normal(scale=0.1, size=true.shape)
    kw = dict(n_seeds=2, epochs=300)
    base = ta.loo_protocol(slam, true, jax.random.PRNGKey(5), **kw)
    moved = true.copy()
    moved[3] += [5.0, -4.0]
    r = ta.loo_protocol(slam, moved, jax.random.PRNGKey(5), **kw)
    np.testing.assert_allclose(r["heldout"][:, 3], base["heldout"][:, 3], rtol=0, atol=1e-12)
    np.testing.assert_allclose(r["se2_heldout"][3], base["se2_heldout"][3], atol=1e-12)
    np.testing.assert_allclose(r["affine_heldout"][3], base["affine_heldout"][3], atol=1e-12)
    # ...while every other fold trained on beacon 3 and does move (so the check can fail).
    others = [i for i in range(7) if i != 3]
    assert np.all(np.abs(r["heldout"][:, others] - base["heldout"][:, others]).max(axis=(0, 2)) > 1e-6)
    # and the held-out error is scored against the moved truth.
    assert not np.isclose(r["rows"][1]["rmse"][0], base["rows"][1]["rmse"][0])


def test_thesis_half_sq_errors_match_recomputed_table_values():
    s = ta.thesis_half_sq_errors(TRUE, SLAM)
    assert s["half_sq"].shape == (15, 2)
    np.testing.assert_allclose(s["avg"], [0.0942, 0.0125], atol=5e-5)
    a = ta.thesis_half_sq_errors(TRUE, ANN)
    np.testing.assert_allclose(a["avg"], [0.0943, 0.0124], atol=5e-5)
    np.testing.assert_allclose(s["half_sq"][0], 0.5 * (TRUE[0] - SLAM[0]) ** 2)


def test_se2_alignment_recovers_known_transform():
    rng = np.random.default_rng(6)
    src = rng.uniform(-20, 20, size=(15, 2))
    th = 0.37
    rot = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
    t = np.array([2.5, -1.25])
    r_hat, t_hat = ta._se2_fit(src, src @ rot.T + t)
    np.testing.assert_allclose(r_hat, rot, atol=1e-12)
    np.testing.assert_allclose(t_hat, t, atol=1e-10)
    # A reflected target must still give a proper rotation.
    r_ref, _ = ta._se2_fit(src, src * [1.0, -1.0])
    assert np.isclose(np.linalg.det(r_ref), 1.0)
    # SE(2) of the thesis SLAM map onto the truth: the README's 0.173 m residual.
    r_s, t_s = ta._se2_fit(SLAM, TRUE)
    assert abs(ta.error_metrics(SLAM @ r_s.T + t_s, TRUE)["rmse"] - 0.173) < 5e-4


def test_affine_fit_recovers_known_affine():
    rng = np.random.default_rng(7)
    src = rng.normal(size=(10, 2))
    a = np.array([[1.1, 0.2], [-0.3, 0.9], [4.0, -2.0]])
    np.testing.assert_allclose(ta._affine_fit(src, ta._affine_apply(a, src)), a, atol=1e-12)


def test_sim_to_real_uses_only_sim_targets():
    rng = np.random.default_rng(8)
    pairs = []
    for _ in range(3):
        t = rng.uniform(-15, 15, size=(10, 2))
        pairs.append((t + [0.4, -0.2], t))
    real_true = rng.uniform(-10, 10, size=(6, 2))
    real_slam = real_true + [0.4, -0.2]
    kw = dict(n_seeds=2, epochs=300)
    r = ta.sim_to_real_protocol(pairs, real_slam, real_true, jax.random.PRNGKey(9), **kw)
    assert r["n_train"] == 30 and r["outputs"].shape == (2, 6, 2)
    r2 = ta.sim_to_real_protocol(pairs, real_slam, real_true + 3.0, jax.random.PRNGKey(9), **kw)
    np.testing.assert_allclose(r2["outputs"], r["outputs"], atol=1e-12)  # real truth unseen
    with pytest.raises(ValueError, match="sim_pairs is empty"):
        ta.sim_to_real_protocol([], real_slam, real_true, jax.random.PRNGKey(0))


@pytest.mark.slow
def test_script_smoke(tmp_path):
    mod = load_script("thesis_ann")
    tdir = tmp_path / "thesis"
    tdir.mkdir()
    hdr = "beacon_row,original_x,original_y,thesis_slam_x,thesis_slam_y,thesis_ann_x,thesis_ann_y\n"
    (tdir / mod.TABLE).write_text(
        hdr + "".join(f"{i + 1}," + ",".join(f"{v:.4f}" for v in row) + "\n" for i, row in enumerate(_TABLE))
    )
    ours = tmp_path / "ours.csv"
    ours.write_text("beacon_row,x,y\n" + "".join(f"{i + 1},{x + 0.1:.4f},{y:.4f}\n" for i, (x, y) in enumerate(TRUE)))
    out = tmp_path / "res"
    rc = mod.main(
        [
            "--thesis-dir",
            str(tdir),
            "--slam-csv",
            str(ours),
            "--out",
            str(out),
            "--seeds",
            "2",
            "--epochs",
            "50",
            "--sweep-ratios",
            "0.5",
            "--sweep-seeds",
            "2",
            "--sim-maps",
            "2",
        ]
    )
    assert rc == 0
    md = (out / "thesis_ann.md").read_text()
    assert "(a) The published protocol" in md and "Leave-one-beacon-out" in md
    assert "ours (ours.csv)" in md
    assert "sim-to-real ANN" in md and "not run:" not in md  # the simulator is built in
    for f in ("error_histogram.png", "training_performance.png"):
        assert (out / "thesis_ann" / f).stat().st_size > 1000
    with pytest.raises(SystemExit, match="thesis table not found"):
        mod.main(["--thesis-dir", str(tmp_path / "nope"), "--out", str(out)])


def test_table_5_2_with_no_beacon_matched():
    """A diverged map (nothing within 1 m of a beacon, or no landmark at all) is a table of
    unmatched rows and dashes, not a crash after summary.json (dslam run / eval / sweeps)."""
    from dslam.experiments.thesis_tables import ORIGINAL, table_5_2_markdown

    for lms in (np.array([[100.0, 100.0]]), np.zeros((0, 2))):
        md = table_5_2_markdown(lms)
        assert md.count("unmatched") == len(ORIGINAL)
        assert "| dslam | 0 | – | – | – | – | – |" in md
    md = table_5_2_markdown(ORIGINAL[:3] + 0.1)
    assert md.count("unmatched") == len(ORIGINAL) - 3 and "| dslam | 3 | 0.141 | 0.141 | 0.141 |" in md

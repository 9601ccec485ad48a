"""assoc.mode: jcbb (joint compatibility branch and bound, dslam.filter.jcbb) against brute
force, the NumPy reference, the simulator with clutter and close landmarks, and the car park."""

import itertools
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from helpers_sim import run_both, sim_config
from dslam.filter import jcbb
from dslam.filter.build import build_model
from dslam.filter.groups import group_steps, to_device
from dslam.filter.scan import run_filter
from dslam.models.measurement import RangeBearing
from dslam.reference.models_np import RangeBearingNP, wrap
from dslam.reference.numpy_ekf import chi2_even_quantiles_np, jcbb_np

GATE = 5.99


def _frame(seed, N=6, M=4, nact=5):
    """A random frame: x (D,), P (D, D) (inactive slots zero), active (N,), z (M, 2), R (M, 2, 2),
    mask (M,). Two landmarks 0.3 m apart; M - 1 observations of random landmarks seen from a
    perturbed pose (with a 0.2 m landmark error), the last a clutter return (sometimes padding)."""
    rng = np.random.default_rng(seed)
    D = 3 + 2 * N
    x = np.zeros(D)
    x[:3] = [0.0, 0.0, 0.1]
    active = np.zeros(N, bool)
    active[:nact] = True
    lm = rng.uniform(-1, 1, (N, 2)) * 3 + np.array([8.0, 0.0])
    lm[1] = lm[0] + rng.normal(0, 0.3, 2)
    x[3:] = np.where(active[:, None], lm, 0).ravel()
    A = rng.normal(0, 0.15, (D, D))
    P = A @ A.T + 0.01 * np.eye(D)
    keep = np.r_[[True] * 3, np.repeat(active, 2)]
    P = np.where(np.outer(keep, keep), P, 0.0)
    meas = RangeBearingNP()
    z = np.zeros((M, 2))
    R = np.tile(np.diag([0.1**2, math.radians(2.0) ** 2]), (M, 1, 1))
    pose = x[:3] + rng.normal(0, 0.1, 3)
    for i in range(M):
        if i < M - 1:
            z[i] = meas.predict(pose, lm[rng.integers(0, N)] + rng.normal(0, 0.2, 2))[0]
        else:
            z[i] = [rng.uniform(3, 12), rng.uniform(-1, 1)]
        z[i] += rng.normal(0, [0.1, math.radians(2.0)])
    mask = np.ones(M, bool)
    mask[-1] = rng.random() < 0.7
    return x, P, active, z, R, mask


def _brute_force(x, P, active, z, R, mask, K):
    """Every hypothesis (each observation unpaired or paired with one of its K individually
    compatible landmarks of lowest NIS, no landmark twice), each joint NIS by a dense solve.
    The best: jointly compatible (every prefix in observation order too, as the depth-first
    search tests it), most pairings, then the lowest joint NIS. Returns (pairings, NIS, pair)."""
    meas = RangeBearingNP()
    M, N = z.shape[0], active.shape[0]
    D = x.shape[0]
    conf = 1.0 - math.exp(-GATE / 2)
    from scipy.stats import chi2

    opts = []
    for i in range(M):
        c = []
        for j in range(N):
            if not (active[j] and mask[i]):
                continue
            zhat, Hx, Hl = meas.predict(x[:3], x[3 + 2 * j : 5 + 2 * j])
            H = np.zeros((2, D))
            H[:, :3], H[:, 3 + 2 * j : 5 + 2 * j] = Hx, Hl
            nu = z[i] - zhat
            nu[1] = wrap(nu[1])
            S = H @ P @ H.T + R[i]
            d = float(nu @ np.linalg.solve(S, nu))
            c.append((d, j, nu, H))
        c.sort(key=lambda t: t[0])
        opts.append([-1] + [j for d, j, _, _ in c[:K] if d < GATE])
        opts[-1] = (opts[-1], {j: (nu, H) for _, j, nu, H in c})

    def nis_of(pairs):
        nu = np.concatenate([opts[i][1][j][0] for i, j in pairs])
        H = np.concatenate([opts[i][1][j][1] for i, j in pairs])
        Rb = np.zeros((2 * len(pairs),) * 2)
        for a, (i, _) in enumerate(pairs):
            Rb[2 * a : 2 * a + 2, 2 * a : 2 * a + 2] = R[i]
        return float(nu @ np.linalg.solve(H @ P @ H.T + Rb, nu))

    best = (0, 0.0, [-1] * M)
    for hyp in itertools.product(*[o[0] for o in opts]):
        used = [j for j in hyp if j >= 0]
        if len(set(used)) < len(used):
            continue
        pairs = [(i, j) for i, j in enumerate(hyp) if j >= 0]
        ok, v = True, 0.0
        for n in range(1, len(pairs) + 1):  # every prefix jointly compatible
            v = nis_of(pairs[:n])
            if v >= chi2.ppf(conf, 2 * n):
                ok = False
                break
        if ok and (len(pairs) > best[0] or (len(pairs) == best[0] and v < best[1])):
            best = (len(pairs), v, list(hyp))
    return best


def _joint_nis(x, P, z, R, pair):
    """Joint NIS of a pairing (dense)."""
    meas = RangeBearingNP()
    rows, nus, Rs = [], [], []
    for i, j in enumerate(pair):
        if j < 0:
            continue
        zhat, Hx, Hl = meas.predict(x[:3], x[3 + 2 * j : 5 + 2 * j])
        H = np.zeros((2, x.shape[0]))
        H[:, :3], H[:, 3 + 2 * j : 5 + 2 * j] = Hx, Hl
        nu = z[i] - zhat
        nu[1] = wrap(nu[1])
        rows.append(H)
        nus.append(nu)
        Rs.append(R[i])
    if not rows:
        return 0.0
    H, nu = np.concatenate(rows), np.concatenate(nus)
    Rb = np.zeros((len(nu),) * 2)
    for a, r in enumerate(Rs):
        Rb[2 * a : 2 * a + 2, 2 * a : 2 * a + 2] = r
    return float(nu @ np.linalg.solve(H @ P @ H.T + Rb, nu))


def _jax_pairing(x, P, active, z, R, mask, K, max_nodes):
    f = jax.jit(jcbb.frame_pairing, static_argnums=(6, 8, 9))
    pair, nodes = f(
        jnp.asarray(x),
        jnp.asarray(P),
        jnp.asarray(active),
        jnp.asarray(z),
        jnp.asarray(R),
        jnp.asarray(mask),
        RangeBearing(),
        jnp.asarray(GATE),
        K,
        max_nodes,
    )
    return np.asarray(pair), int(nodes)


def test_chi2_quantiles_match_scipy():
    for gate in (5.99, 9.21, 2.0):
        q = np.asarray(jcbb.chi2_even_quantiles(jnp.asarray(gate, jnp.float64), 12))
        np.testing.assert_allclose(q, chi2_even_quantiles_np(gate, 12), rtol=1e-10)
        assert abs(q[1] - gate) < 1e-9  # one pairing: the individual gate itself
    q32 = np.asarray(jcbb.chi2_even_quantiles(jnp.asarray(5.99, jnp.float32), 12))
    np.testing.assert_allclose(q32, chi2_even_quantiles_np(5.99, 12), rtol=1e-5)


@pytest.mark.parametrize("K", [2, 6])
def test_jcbb_equals_brute_force_on_random_frames(K):
    """The search finds the brute-force optimum (same pairings; the joint NIS to rounding), and
    the NumPy reference visits the same nodes and returns the same pairing."""
    paired = 0
    for seed in range(60):
        x, P, active, z, R, mask = _frame(seed)
        n_best, nis_best, pair_best = _brute_force(x, P, active, z, R, mask, K)
        pj, nodes_j = _jax_pairing(x, P, active, z, R, mask, K, 100_000)
        pn, nodes_n = jcbb_np(x, P, active, z, R, mask, RangeBearingNP(), GATE, K, 100_000)
        assert list(pj) == list(pn) and nodes_j == nodes_n, seed
        assert int((pj >= 0).sum()) == n_best, seed
        assert list(pj) == pair_best, (seed, list(pj), pair_best)
        assert abs(_joint_nis(x, P, z, R, pj) - nis_best) <= 1e-9 * max(1.0, nis_best)
        paired += n_best
    assert paired > 60, "the frames must exercise pairings"


def test_a_search_cut_short_keeps_a_complete_jointly_compatible_hypothesis():
    x, P, active, z, R, mask = _frame(3, N=8, M=6, nact=8)
    full, nodes = _jax_pairing(x, P, active, z, R, mask, 4, 100_000)
    assert nodes > 12
    cut, n_cut = _jax_pairing(x, P, active, z, R, mask, 4, 12)
    assert n_cut == 12
    pn, nn_cut = jcbb_np(x, P, active, z, R, mask, RangeBearingNP(), GATE, 4, 12)
    assert list(cut) == list(pn) and nn_cut == 12
    assert (cut >= 0).sum() <= (full >= 0).sum()
    used = cut[cut >= 0]
    assert len(set(used.tolist())) == len(used)


def _assoc_errors(seq, res):
    """(correct updates, wrong updates): an update is wrong when a real observation (id >= 0)
    updates a landmark created by an observation of another real landmark."""
    d, s, zid = np.asarray(res.out.decision), np.asarray(res.out.slot), seq.steps.z_id
    label, good, bad = {}, 0, 0
    for k, m in zip(*np.nonzero(seq.steps.z_mask)):
        if d[k, m] == 2:
            label[s[k, m]] = zid[k, m]
        elif d[k, m] == 1 and zid[k, m] >= 0:
            lab = label.get(s[k, m], -1)
            good += int(lab == zid[k, m])
            bad += int(lab >= 0 and lab != zid[k, m])
    return good, bad


def _run(cfg, seq, dtype=jnp.float64):
    g = seq.steps.z_mask.shape[1] if cfg.assoc.mode == "jcbb" else None
    steps = to_device(group_steps(seq.steps, group_obs=g), dtype)
    return jax.jit(run_filter)(build_model(cfg).astype(dtype), steps, jnp.asarray(seq.pose0, dtype))


CLUTTER = {
    "sim.twin_beacons_m": 1.0,
    "sim.clutter_per_frame": 0.2,
    "sim.control_std": [0.3, 3.0],
    "noise.control_std": [0.3, 3.0],
}


@pytest.mark.slow  # fast tier: pytest -m 'not slow' (measured >= 13 s)
def test_jcbb_matches_numpy_reference_with_clutter_and_twins():
    """float64: the scan and the NumPy reference take the same decisions and agree to rounding."""
    cfg = sim_config("ackermann", "jcbb", duration=10.0, capacity=40, **CLUTTER)
    res, ref, seq = run_both(cfg)
    assert seq.steps.z_mask.shape[1] >= 12 and ((seq.steps.z_id == -1) & seq.steps.z_mask).sum() >= 5
    dec = np.asarray(res.out.decision)
    assert (dec == ref["decision"]).all()
    assert (np.asarray(res.out.slot) == ref["slot"]).all()
    assert (dec == 1).sum() > 100 and (dec == 3).sum() > 0
    np.testing.assert_allclose(np.asarray(res.out.pose), ref["pose"], rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.asarray(res.final.cov), ref["cov"], rtol=0, atol=1e-11)


def test_jcbb_split_frames_are_refused():
    cfg = sim_config("ackermann", "jcbb", duration=3.0)
    seq = __import__("dslam.data.sim", fromlist=["simulate"]).simulate(cfg)
    steps = to_device(group_steps(seq.steps, group_obs=2), jnp.float64)
    with pytest.raises(ValueError, match="whole frame"):
        run_filter(build_model(cfg), steps, jnp.asarray(seq.pose0))


@pytest.mark.slow  # fast tier: pytest -m 'not slow' (measured >= 13 s)
def test_jcbb_beats_nearest_neighbour_with_clutter_and_close_landmarks():
    """Twin beacons 1 m apart, clutter, large odometry noise: nearest neighbour pairs real
    observations with the wrong landmark (the twin, or one landmark for two observations);
    JCBB's joint test and one-to-one pairing make far fewer such mistakes."""
    from dslam.data.sim import simulate

    out = {}
    for mode in ("nn", "jcbb"):
        cfg = sim_config("ackermann", mode, duration=40.0, capacity=120, **CLUTTER)
        seq = simulate(cfg)
        res = _run(cfg, seq)
        e = np.linalg.norm(np.asarray(res.out.pose)[:, :2] - seq.truth.pose[:, :2], axis=1)
        out[mode] = _assoc_errors(seq, res) + (float(np.sqrt(np.mean(e**2))),)
    (g_nn, b_nn, ate_nn), (g_j, b_j, ate_j) = out["nn"], out["jcbb"]
    assert b_nn >= 30, out  # nearest neighbour fails
    assert b_j <= b_nn / 3, out  # JCBB does not
    assert g_j >= 0.95 * g_nn, out  # without giving up the right pairings
    assert ate_j <= ate_nn * 1.1 + 0.05, out


@pytest.mark.slow  # fast tier: pytest -m 'not slow' (measured >= 13 s)
def test_jcbb_float32_runs_without_nan():
    from dslam.data.sim import simulate

    cfg = sim_config("ackermann", "jcbb", duration=20.0, capacity=48, **CLUTTER)
    seq = simulate(cfg)
    res = _run(cfg, seq, jnp.float32)
    assert np.isfinite(np.asarray(res.out.pose)).all() and np.isfinite(np.asarray(res.final.cov)).all()
    assert (np.asarray(res.out.decision) == 1).sum() > 100


@pytest.mark.slow  # fast tier: pytest -m 'not slow' (measured >= 13 s)
def test_grad_through_the_jcbb_scan():
    """The choice carries no gradient (stop_gradient); the updates it selects do: the gradient
    is finite and equals central differences (the decisions do not move for a small step)."""
    import equinox as eqx
    from dslam.data.sim import simulate

    cfg = sim_config("ackermann", "jcbb", duration=8.0, capacity=32, **CLUTTER)
    seq = simulate(cfg)
    steps = to_device(group_steps(seq.steps, group_obs=seq.steps.z_mask.shape[1]), jnp.float64)
    model = build_model(cfg)
    truth = jnp.asarray(seq.truth.pose[:, :2])
    pose0 = jnp.asarray(seq.pose0)

    def loss(log_meas_std):
        m = eqx.tree_at(lambda mm: mm.noise.log_meas_std, model, log_meas_std)
        res = run_filter(m, steps, pose0)
        return jnp.mean(jnp.sum((res.out.pose[:, :2] - truth) ** 2, axis=-1))

    p = model.noise.log_meas_std
    g = np.asarray(jax.jit(jax.grad(loss))(p))
    assert np.isfinite(g).all() and np.abs(g).max() > 0
    f = jax.jit(loss)
    eps = 1e-5
    for i in range(2):
        dp = jnp.zeros_like(p).at[i].set(eps)
        fd = (float(f(p + dp)) - float(f(p - dp))) / (2 * eps)
        assert abs(fd - g[i]) <= 1e-4 * max(1.0, abs(fd)), (i, fd, g[i])


@pytest.mark.slow
def test_carpark_with_jcbb_maps_the_15_beacons(tmp_path):
    """configs/carpark_thesis.yaml with assoc.mode=jcbb runs and maps the 15 beacons."""
    import os

    if not os.environ.get("DSLAM_DATA"):
        pytest.skip("DSLAM_DATA not set")
    from dslam.config import load_config
    from dslam.experiments.run import run_config

    cfg = load_config("configs/carpark_thesis.yaml", ["assoc.mode=jcbb", "output.plots=false"])
    s = run_config(cfg, out_dir=tmp_path, log=lambda *a, **k: None)
    assert s["landmarks_true"] == 15 and s["landmarks_matched"] == 15, s
    assert s["landmarks_spurious"] == 0 and s["ate_rmse_m"] < 1.0, s


def test_bench_scores_precision_and_recall_by_the_true_ids():
    """scripts/bench/jcbb_bench.py: the noassoc observations get the full file's ids by their
    measurement (whatever their order in a step), and the scores count as documented."""
    from types import SimpleNamespace

    from conftest import load_script

    bench = load_script("jcbb_bench")
    z = np.array(
        [[[5.0, 0.1], [7.0, 0.2]], [[5.1, 0.1], [7.1, 0.2]], [[9.0, -0.3], [1.0, 0.0]], [[7.2, 0.2], [5.2, 0.1]]]
    )
    mask = np.array([[1, 1], [1, 1], [1, 0], [1, 1]], bool)
    full = SimpleNamespace(z=z, z_mask=mask, z_id=np.array([[10, 20], [10, 20], [30, -1], [20, 10]]))
    noassoc = SimpleNamespace(z=z[:, ::-1].copy(), z_mask=mask[:, ::-1].copy(), z_id=-np.ones((4, 2), int))
    ids = bench.true_ids(noassoc, full)
    assert ids.tolist() == [[20, 10], [20, 10], [-1, 30], [10, 20]]
    with pytest.raises(ValueError, match="no twin"):
        bench.true_ids(SimpleNamespace(z=z + 0.5, z_mask=mask, z_id=full.z_id), full)
    # step 0: two new landmarks (slots 0: id 20, 1: id 10); step 1: one right, one wrong update;
    # step 2: a new landmark (id 30); step 3: both right
    dec = np.array([[2, 2], [1, 1], [0, 2], [1, 1]])
    slot = np.array([[0, 1], [0, 0], [-1, 2], [1, 0]])
    s = bench.association_scores(dec, slot, noassoc.z_mask, ids)
    assert s["updates"] == 4 and s["correct_updates"] == 3 and s["pairable_observations"] == 4
    assert s["precision"] == 0.75 and s["recall"] == 0.75

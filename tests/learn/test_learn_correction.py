"""The learned correction (dslam.learn.correction): identity at init, lag, reports."""

from __future__ import annotations

import math

import jax


import equinox as eqx  # noqa: E402
import jax.numpy as jnp  # noqa: E402
import numpy as np  # noqa: E402
import pytest  # noqa: E402

from dslam.config import load_config  # noqa: E402
from dslam.experiments.run import execute  # noqa: E402
from dslam.filter.build import build_model  # noqa: E402
from dslam.learn.correction import input_scales, learned_values, make_correction  # noqa: E402
from dslam.learn.train import load_spec, trainable_spec  # noqa: E402

BASE = ["sim.duration_s=20", "filter.capacity=16", "net.width=8", "net.depth=2"]
SCALES = {"u_in": [2.4, 0.3], "dt_in": 0.025, "r_in": 17.0, "b_in": 0.9}


def cfg_with(*extra):
    return load_config("configs/sim.yaml", BASE + list(extra))


@pytest.mark.slow  # fast tier: pytest -m 'not slow' (measured >= 13 s)
def test_untrained_correction_is_exactly_the_baseline():
    cfg = cfg_with(
        "net.motion=true",
        "net.measurement=true",
        "net.hetero=true",
        "net.residual=true",
        "net.range_bearing=3",
        "sim.steer_bias_deg=2.0",
        "sim.range_bias_m=0.1",
    )
    seq = load_spec(cfg, "sim")
    base, _, _ = execute(cfg, seq)
    corr = make_correction(cfg, input_scales([seq]), jax.random.PRNGKey(3))
    assert corr.init_aux(jnp.float64) == ()  # no lag: no recurrent state
    assert corr.u_net is not None and corr.z_net is not None and corr.q_net is not None
    assert corr.z_rb is not None and corr.z_rb.shape == (3,)
    learned, _, _ = execute(cfg, seq, model=build_model(cfg, correction=corr))
    # 1e-12 relative and absolute: the two programs compile differently (XLA may fuse and
    # reorder differently); the observed differences are ~1e-15 relative (NIS values ~1e3)
    for name, a, b in zip(base.out._fields, base.out, learned.out):
        np.testing.assert_allclose(np.asarray(b, float), np.asarray(a, float), rtol=1e-12, atol=1e-12, err_msg=name)
    np.testing.assert_allclose(learned.final.cov, base.final.cov, rtol=1e-12, atol=1e-12)
    np.testing.assert_array_equal(learned.final.ids, base.final.ids)
    assert learned.aux == ()


@pytest.mark.parametrize("with_affine", [False, True])
def test_range_bearing_polynomial_scales_the_range_only(with_affine):
    """range' = range (1 + a1 x + a2 x^2), x = bearing / b_in, on top of the affine part;
    the bearing is untouched by this part; the part alone (net.measurement off) works too."""
    extra = ["net.measurement=true", "net.residual=false"] if with_affine else []
    cfg = cfg_with("net.range_bearing=2", *extra)
    corr = make_correction(cfg, SCALES, jax.random.PRNGKey(0))
    assert (corr.z_gain is not None) == with_affine and corr.b_in == SCALES["b_in"]
    z = jnp.array([[10.0, 0.0], [4.0, 0.45], [7.0, -0.9], [1.0, 0.0]])
    np.testing.assert_array_equal(corr.observations(z), z)  # zero-initialised: identity
    a1, a2 = 0.02, -0.05
    corr = eqx.tree_at(lambda c: c.z_rb, corr, jnp.array([a1, a2]))
    if with_affine:
        corr = eqx.tree_at(lambda c: c.z_gain, corr, jnp.array([0.1, 0.0]))
    x = np.asarray(z[:, 1]) / SCALES["b_in"]
    g = 1.1 if with_affine else 1.0
    want_r = np.asarray(z[:, 0]) * (g + a1 * x + a2 * x**2)
    got = np.asarray(corr.observations(z))
    np.testing.assert_allclose(got[:, 0], want_r, rtol=1e-14)
    np.testing.assert_array_equal(got[:, 1], z[:, 1])
    v = learned_values(build_model(cfg, correction=corr))["range_bearing"]
    np.testing.assert_allclose(v["coefficients"], [a1, a2])
    xb = math.radians(30.0) / SCALES["b_in"]
    assert v["range_scale_at_deg"]["+30"] == pytest.approx(1 + a1 * xb + a2 * xb**2, rel=1e-12)
    assert v["range_scale_at_deg"]["+0"] == pytest.approx(1.0, abs=1e-15)
    # a gradient reaches the coefficients through the filter input
    grad = jax.grad(lambda c: jnp.sum(c.observations(z)[:, 0] ** 2))(corr)
    assert np.all(np.asarray(grad.z_rb) != 0.0)


def test_all_parts_off_gives_no_correction():
    from dslam.models.base import NoCorrection

    cfg = cfg_with()
    corr = make_correction(cfg, SCALES, jax.random.PRNGKey(0))
    assert isinstance(corr, NoCorrection)


def test_affine_correction_and_equivalent_injected_values():
    cfg = cfg_with("net.motion=true", "net.measurement=true", "net.residual=false")
    c = make_correction(cfg, SCALES, jax.random.PRNGKey(0))
    s, b = 0.05, math.radians(2.0)  # measured = true (1 + s) + b
    g = 1.0 / (1.0 + s)
    c = eqx.tree_at(
        lambda m: (m.u_gain, m.u_offset), c, (jnp.array([g - 1.0, g - 1.0]), jnp.array([-b * g / 2.4, -b * g / 0.3]))
    )
    u_true = jnp.array([2.0, 0.1])
    u_meas = u_true * (1 + s) + b
    np.testing.assert_allclose(c.corrected_controls(u_meas, 0.025), u_true, atol=1e-12)
    model = build_model(cfg, correction=c)
    rep = learned_values(model)["motion"]
    assert rep["speed"]["equiv_scale_error"] == pytest.approx(s)
    assert rep["steer"]["equiv_bias"] == pytest.approx(2.0)
    assert rep["steer"]["unit"] == "deg"


def test_physical_affine_masks_gain_and_offset():
    cfg = cfg_with("net.motion=true", "net.affine=physical", "net.residual=false")
    c = make_correction(cfg, SCALES, jax.random.PRNGKey(0))
    assert c.u_gain_mask == (1.0, 0.0) and c.u_offset_mask == (0.0, 1.0)
    c = eqx.tree_at(lambda m: (m.u_gain, m.u_offset), c, (jnp.array([0.1, 0.1]), jnp.array([0.1, 0.1])))
    u = jnp.array([2.0, 0.1])
    np.testing.assert_allclose(c.corrected_controls(u, 0.025), [2.0 * 1.1, 0.1 + 0.1 * 0.3], atol=1e-12)


def test_control_lag_first_order_response():
    cfg = cfg_with("net.lag=true", "net.lag_init_s=0.2")
    c = make_correction(cfg, SCALES, jax.random.PRNGKey(0))
    aux = c.init_aux(jnp.float64)
    # dt = 0 before the start changes nothing and does not start the filter
    u0, aux = c.controls(jnp.array([5.0, 1.0]), 0.0, aux)
    assert float(aux[1]) == 0.0
    # the first real step starts at the command, then a step input is followed at a = dt/(tau+dt)
    u1, aux = c.controls(jnp.array([1.0, 0.0]), 0.05, aux)
    np.testing.assert_allclose(u1, [1.0, 0.0], atol=1e-15)
    a = 0.05 / (0.2 + 0.05)
    u2, aux = c.controls(jnp.array([2.0, 1.0]), 0.05, aux)
    np.testing.assert_allclose(u2, [1.0 + a, a], atol=1e-12)
    u3, aux2 = c.controls(jnp.array([9.0, 9.0]), 0.0, aux)  # a no-op step holds the state
    np.testing.assert_allclose(u3, u2, atol=0)
    np.testing.assert_allclose(aux2[0], aux[0], atol=0)


def test_trainable_spec_excludes_gates():
    cfg = cfg_with("net.motion=true")
    model = build_model(cfg, correction=make_correction(cfg, SCALES, jax.random.PRNGKey(0)))
    spec = trainable_spec(model, learn_noise=True)
    assert spec.gates is False
    assert all(jax.tree_util.tree_leaves(spec.noise))
    assert spec.correction.u_gain is True
    spec = trainable_spec(model, learn_noise=False)
    assert not any(jax.tree_util.tree_leaves(spec.noise))


def _randomise_mlps(corr, key):
    """Every MLP's last layer random (a trained net), so that its output depends on the input."""
    for i, name in enumerate(("u_net", "z_net", "q_net", "r_net")):
        k = jax.random.fold_in(key, i)
        corr = eqx.tree_at(
            lambda c: getattr(c, name).layers[-1].weight,
            corr,
            jax.random.normal(k, getattr(corr, name).layers[-1].weight.shape),
        )
    return corr


def test_input_box_is_the_training_range_and_clips_only_outside_it():
    """net.clip_inputs: the box is the training data's range (every step, every real
    observation); inside it every MLP part equals the unclipped net; outside it each part
    gives its value at the box's edge; the affine terms see the raw inputs."""
    cfg = cfg_with(
        "net.motion=true", "net.measurement=true", "net.hetero=true", "net.residual=true", "net.clip_inputs=true"
    )
    seq = load_spec(cfg, "sim")
    st = seq.steps
    sc = input_scales([seq])
    zr = np.asarray(st.z)[np.asarray(st.z_mask)]
    np.testing.assert_array_equal(sc["u_lo"], np.asarray(st.u).min(axis=0))
    np.testing.assert_array_equal(sc["u_hi"], np.asarray(st.u).max(axis=0))
    assert sc["dt_span"] == [float(np.min(st.dt)), float(np.max(st.dt))]
    assert sc["r_span"] == [float(zr[:, 0].min()), float(zr[:, 0].max())]
    assert sc["b_span"] == [float(zr[:, 1].min()), float(zr[:, 1].max())]
    key = jax.random.PRNGKey(5)
    clipped = _randomise_mlps(make_correction(cfg, sc, key), key)
    raw = _randomise_mlps(
        make_correction(
            cfg_with(
                "net.motion=true",
                "net.measurement=true",
                "net.hetero=true",
                "net.residual=true",
                "net.clip_inputs=false",
            ),
            sc,
            key,
        ),
        key,
    )
    assert clipped.box is not None and raw.box is None
    # inside: every training step and observation gives the same numbers
    idx = np.linspace(0, st.num_steps - 1, 40).astype(int)
    for k in idx:
        u, dt = jnp.asarray(st.u[k]), jnp.asarray(st.dt[k])
        np.testing.assert_array_equal(clipped.corrected_controls(u, dt), raw.corrected_controls(u, dt))
        np.testing.assert_array_equal(clipped.control_scales(u, dt), raw.control_scales(u, dt))
    z_in = jnp.asarray(zr[:: max(1, len(zr) // 40)])
    np.testing.assert_array_equal(clipped.observations(z_in), raw.observations(z_in))
    np.testing.assert_array_equal(jax.vmap(clipped.meas_scales)(z_in), jax.vmap(raw.meas_scales)(z_in))
    # outside: the value at the edge (MLP parts), while the affine part follows the raw input
    hi_u = jnp.asarray(sc["u_hi"]) + jnp.array([1.5, 0.4])
    dt_hi = sc["dt_span"][1] * 3.0
    edge_u, edge_dt = jnp.asarray(sc["u_hi"]), jnp.asarray(sc["dt_span"][1])
    np.testing.assert_array_equal(clipped.control_scales(hi_u, dt_hi), raw.control_scales(edge_u, edge_dt))
    assert not np.allclose(raw.control_scales(hi_u, dt_hi), raw.control_scales(edge_u, edge_dt))
    resid = lambda c, u, dt: c.u_net(c._u_features(u, dt))  # noqa: E731
    np.testing.assert_array_equal(resid(clipped, hi_u, dt_hi), resid(raw, edge_u, edge_dt))
    gain = 1.0 + clipped.u_gain * jnp.asarray(clipped.u_gain_mask)
    np.testing.assert_allclose(
        clipped.corrected_controls(hi_u, dt_hi) - hi_u * gain,
        clipped.corrected_controls(edge_u, edge_dt) - edge_u * gain,
        rtol=1e-12,
        atol=1e-12,
    )
    z_out = jnp.array([[sc["r_span"][1] + 30.0, sc["b_span"][0] - 0.5]])
    z_edge = jnp.array([[sc["r_span"][1], sc["b_span"][0]]])
    np.testing.assert_array_equal(jax.vmap(clipped.meas_scales)(z_out), jax.vmap(raw.meas_scales)(z_edge))
    assert not np.allclose(jax.vmap(raw.meas_scales)(z_out), jax.vmap(raw.meas_scales)(z_edge))
    np.testing.assert_allclose(
        clipped.observations(z_out) - z_out * (1.0 + clipped.z_gain),
        clipped.observations(z_edge) - z_edge * (1.0 + clipped.z_gain),
        rtol=1e-12,
        atol=1e-12,
    )


def test_input_box_round_trips_and_old_scales_have_none():
    """The box is stored with the scales a checkpoint keeps (correction_scales) and rebuilt
    from them; asking to clip with scales written before the box existed (no range keys) is an
    error that says what to do; without training observations only the controls are clipped."""
    from dslam.learn.correction import correction_scales

    cfg = cfg_with("net.motion=true", "net.hetero=true", "net.clip_inputs=true")
    seq = load_spec(cfg, "sim")
    corr = make_correction(cfg, input_scales([seq]), jax.random.PRNGKey(0))
    again = make_correction(cfg, correction_scales(corr), jax.random.PRNGKey(0))
    assert again.box == corr.box and corr.box is not None
    with pytest.raises(ValueError, match="net.clip_inputs: the correction scales have no training input ranges"):
        make_correction(cfg, SCALES, jax.random.PRNGKey(0))  # scales of an older checkpoint
    no_obs = dict(input_scales([seq]), r_span=None, b_span=None)  # no training observations
    box = make_correction(cfg, no_obs, jax.random.PRNGKey(0)).box
    assert box[2] is None and box[3] is None and box[0] == corr.box[0]
    assert (
        make_correction(cfg_with("net.motion=true", "net.hetero=true"), input_scales([seq]), jax.random.PRNGKey(0)).box
        is None
    )  # off by default

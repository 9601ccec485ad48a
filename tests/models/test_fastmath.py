"""dslam.models.fastmath: vectorisable sin/cos/tan/atan2 against NumPy (libm), in ulp."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dslam.models import fastmath as fm

RNG = np.random.default_rng(7)


def ulp_err(got, ref):
    """|got - ref| in units of the last place of ref (of 1e-300 near zero)."""
    got, ref = np.asarray(got, np.float64), np.asarray(ref, np.float64)
    return np.abs(got - ref) / np.spacing(np.maximum(np.abs(ref), 1e-300))


def test_pi_half_split_is_exact_to_double():
    assert fm._C1 + fm._C2 + fm._C3 == math.pi / 2
    assert fm._C2 != 0.0 and abs(fm._C3) < 1e-20
    # k * C1 and k * C2 are exact (the float product equals the rational one) for |k| < 2^20
    from fractions import Fraction

    for k in (1.0, 3.0, 2.0**19 - 1, 2.0**20 - 1, -(2.0**20 - 1), 777777.0):
        for c in (fm._C1, fm._C2):
            assert Fraction(k * c) == Fraction(k) * Fraction(c), (k, c)


def _rounded(f, *args):
    """``f`` in long double, rounded to float64: the correctly rounded value but for rare ties (NumPy's
    own float64 sin / arctan2 depend on the CPU's code path: 1 ulp apart here at 1769 of 200k points)."""
    return np.asarray(f(*(np.asarray(a, np.longdouble) for a in args)), np.float64)


@pytest.mark.parametrize("scale", [1.0, 4.0, 100.0, 1e4])
def test_sincos_within_two_ulp_of_the_rounded_value(scale):
    x = RNG.uniform(-scale, scale, 100_000)
    s, c = jax.jit(fm.sincos)(x)
    # relative error in ulp, except where the value is near zero (absolute error then)
    assert np.max(np.abs(np.asarray(s) - np.sin(x))) <= 2.5e-16
    assert np.max(np.abs(np.asarray(c) - np.cos(x))) <= 2.5e-16
    big = np.abs(np.sin(x)) > 0.1
    assert ulp_err(np.asarray(s)[big], _rounded(np.sin, x)[big]).max() <= 2


def test_sincos_exact_points_and_quadrants():
    x = np.array([0.0, math.pi / 2, math.pi, -math.pi / 2, 3 * math.pi / 2, -math.pi, 2 * math.pi, 1e-300])
    s, c = fm.sincos(x)
    np.testing.assert_allclose(np.asarray(s), np.sin(x), rtol=0, atol=3e-16)
    np.testing.assert_allclose(np.asarray(c), np.cos(x), rtol=0, atol=3e-16)
    x = RNG.uniform(0.1, 1.4, 1000)
    np.testing.assert_allclose(np.asarray(fm.tan(x)), np.tan(x), rtol=4e-16 * 8)


def test_atan2_within_two_ulp_of_the_rounded_value_over_all_magnitudes_and_quadrants():
    n = 200_000
    y = RNG.normal(size=n) * np.exp(RNG.uniform(-20, 20, n))
    x = RNG.normal(size=n) * np.exp(RNG.uniform(-20, 20, n))
    got = np.asarray(jax.jit(fm.atan2)(y, x))
    assert ulp_err(got, _rounded(np.arctan2, y, x)).max() <= 2
    # the reduction edges tan((2k - 1) pi / 32) and the octant boundaries, from both sides
    t = np.array([math.tan((2 * k - 1) * math.pi / 32) for k in range(1, 5)] + [1.0])
    t = np.concatenate([np.nextafter(t, 0), t, np.nextafter(t, 2)])
    for yy, xx in [(t, np.ones_like(t)), (np.ones_like(t), t), (-t, -np.ones_like(t)), (t, -np.ones_like(t))]:
        assert ulp_err(fm.atan2(yy, xx), _rounded(np.arctan2, yy, xx)).max() <= 2


def test_atan2_axes_and_origin_as_numpy():
    pts = np.array(
        [
            [0.0, 0.0],
            [0.0, 1.0],
            [0.0, -1.0],
            [1.0, 0.0],
            [-1.0, 0.0],
            [1e-300, 1.0],
            [1.0, 1e-300],
            [5.0, 5.0],
            [-5.0, -5.0],
            [3.0, -3.0],
        ]
    )
    np.testing.assert_array_max_ulp(np.asarray(fm.atan2(pts[:, 0], pts[:, 1])), np.arctan2(pts[:, 0], pts[:, 1]), 1)


def test_derivatives_are_the_exact_ones():
    for x in [-7.0, -0.3, 0.0, 0.9, 2.5, 40.0]:
        ds, dc = jax.jacfwd(fm.sincos)(x)
        assert float(ds) == pytest.approx(math.cos(x), abs=1e-15)
        assert float(dc) == pytest.approx(-math.sin(x), abs=1e-15)
        assert float(jax.grad(fm.sin)(x)) == pytest.approx(math.cos(x), abs=1e-15)
    assert float(jax.grad(fm.tan)(0.3)) == pytest.approx(1 / math.cos(0.3) ** 2, rel=1e-15)
    for y, x in [(0.3, -0.7), (-2.0, 0.1), (1e-3, 5.0)]:
        gy, gx = jax.grad(fm.atan2, argnums=(0, 1))(y, x)
        ry, rx = jax.grad(jnp.arctan2, argnums=(0, 1))(y, x)
        assert float(gy) == pytest.approx(float(ry), rel=1e-14) and float(gx) == pytest.approx(float(rx), rel=1e-14)


def test_vmap_and_float32():
    x = RNG.uniform(-10, 10, (4, 50))
    s = jax.vmap(fm.sin)(jnp.asarray(x))
    np.testing.assert_allclose(np.asarray(s), np.sin(x), atol=3e-16)
    x32 = jnp.asarray(x, jnp.float32)
    s32, c32 = fm.sincos(x32)
    a32 = fm.atan2(x32, x32[::-1])
    assert s32.dtype == c32.dtype == a32.dtype == jnp.float32
    np.testing.assert_allclose(np.asarray(s32), np.sin(x), atol=2e-6)
    np.testing.assert_allclose(np.asarray(a32), np.arctan2(x, x[::-1]), atol=2e-6)

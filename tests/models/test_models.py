"""Model maths: closed-form and hand-derived Jacobians against autodiff."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dslam.models.measurement import RangeBearing
from dslam.models.motion import Ackermann, SE2Odometry, Unicycle
from dslam.reference.models_np import AckermannNP, RangeBearingNP, SE2NP, UnicycleNP

RNG = np.random.default_rng(1)

PAIRS = [
    (Ackermann(), AckermannNP(), [2.0, 0.3]),
    (Unicycle(), UnicycleNP(), [1.0, 0.4]),
    (SE2Odometry(), SE2NP(), [0.1, 0.02, 0.05]),
]


@pytest.mark.parametrize("jmodel,nmodel,u", PAIRS)
def test_numpy_motion_jacobians_match_autodiff(jmodel, nmodel, u):
    for _ in range(5):
        pose = RNG.normal(size=3) * [5, 5, 2]
        uu = np.asarray(u) * (1 + 0.3 * RNG.normal(size=len(u)))
        new, F, G = nmodel.step(pose, uu, 0.025)
        jnew = jmodel.step(jnp.asarray(pose), jnp.asarray(uu), 0.025)
        jF, jG = jax.jacfwd(jmodel.step, argnums=(0, 1))(jnp.asarray(pose), jnp.asarray(uu), 0.025)
        np.testing.assert_allclose(new, np.asarray(jnew), atol=1e-13)
        np.testing.assert_allclose(F, np.asarray(jF), atol=1e-12)
        np.testing.assert_allclose(G, np.asarray(jG), atol=1e-12)
        cnew, cF, cG = jmodel.step_and_jacobians(jnp.asarray(pose), jnp.asarray(uu), 0.025)
        np.testing.assert_allclose(np.asarray(cnew), np.asarray(jnew), atol=1e-13)
        np.testing.assert_allclose(np.asarray(cF), np.asarray(jF), atol=1e-12)
        np.testing.assert_allclose(np.asarray(cG), np.asarray(jG), atol=1e-12)


def test_ackermann_encoder_conversion_and_laser_offset():
    m = AckermannNP(L=2.83, H=0.76, a=3.78, b=0.5)
    ve, al = 2.0, 0.2
    vc = ve / (1 - math.tan(al) * 0.76 / 2.83)
    new, _, _ = m.step(np.zeros(3), [ve, al], 0.1)
    w = vc * math.tan(al) / 2.83
    assert new[0] == pytest.approx(0.1 * (vc - w * 0.5))
    assert new[1] == pytest.approx(0.1 * w * 3.78)
    assert new[2] == pytest.approx(0.1 * w)


@pytest.mark.parametrize("offset", [(0.0, 0.0, 0.0), (0.3, -0.2, math.pi / 2)])
def test_measurement_jacobians(offset):
    jm = RangeBearing(*offset)
    nm = RangeBearingNP(*offset)
    for _ in range(5):
        pose = RNG.normal(size=3) * [3, 3, 2]
        lm = pose[:2] + RNG.normal(size=2) * 5
        z, Hx, Hl = nm.predict(pose, lm)
        jz, jHx, jHl = jm.predict_and_jacobians(jnp.asarray(pose), jnp.asarray(lm))
        aHx, aHl = jax.jacfwd(jm.predict, argnums=(0, 1))(jnp.asarray(pose), jnp.asarray(lm))
        np.testing.assert_allclose(np.asarray(jz), z, atol=1e-12)
        for a, b, c in [(jHx, aHx, Hx), (jHl, aHl, Hl)]:
            np.testing.assert_allclose(np.asarray(a), np.asarray(b), atol=1e-12)
            np.testing.assert_allclose(np.asarray(a), c, atol=1e-12)
        lm2, Gx, Gz = nm.inverse(pose, z)
        np.testing.assert_allclose(lm2, lm, atol=1e-10)
        aGx, aGz = jax.jacfwd(jm.inverse, argnums=(0, 1))(jnp.asarray(pose), jnp.asarray(z))
        np.testing.assert_allclose(Gx, np.asarray(aGx), atol=1e-12)
        np.testing.assert_allclose(Gz, np.asarray(aGz), atol=1e-12)


def test_carpark_bearing_convention():
    """Expected bearing = atan2(dy, dx) - phi + pi/2: a landmark straight ahead is at 90 deg."""
    m = RangeBearing(bearing_offset=math.pi / 2)
    z = m.predict(jnp.asarray([1.0, 1.0, 0.3]), jnp.asarray([1.0 + 5 * math.cos(0.3), 1.0 + 5 * math.sin(0.3)]))
    assert float(z[0]) == pytest.approx(5.0)
    assert float(z[1]) == pytest.approx(math.pi / 2)


@pytest.mark.parametrize("offset", [(0.0, 0.0, 0.0), (3.78, 0.5, math.pi / 2)])
def test_association_innovations_match_predict_then_wrap(offset):
    """The all-slot innovations (angle between beam and landmark direction, fast atan2) equal
    ``innovation(z, predict(...))`` with its two wraps, and carry the same Jacobians."""
    from dslam.models.measurement import innovation

    jm = RangeBearing(*offset)
    for _ in range(5):
        pose = jnp.asarray(RNG.normal(size=3) * [3, 3, 4])
        lms = pose[:2] + jnp.asarray(RNG.normal(size=(64, 2)) * 8)
        z = jnp.asarray([RNG.uniform(1, 20), RNG.uniform(-math.pi, math.pi)])
        nu, Hx, Hl = jm.innovations_and_jacobians(pose, lms, z)
        zh, Hx2, Hl2 = jax.vmap(jm.predict_and_jacobians, in_axes=(None, 0))(pose, lms)
        nu2 = innovation(z[None], zh)
        db = np.abs(np.asarray(nu[:, 1] - nu2[:, 1]))
        db = np.minimum(db, 2 * math.pi - db)  # +pi and -pi are the same innovation
        assert db.max() <= 4e-15
        np.testing.assert_allclose(np.asarray(nu[:, 0]), np.asarray(nu2[:, 0]), rtol=0, atol=1e-14)
        np.testing.assert_array_equal(np.asarray(Hx), np.asarray(Hx2))
        np.testing.assert_array_equal(np.asarray(Hl), np.asarray(Hl2))

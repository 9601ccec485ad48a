"""sin, cos, tan and atan2 from adds, multiplies and divides, so that XLA:CPU vectorises them.

XLA:CPU evaluates float64 ``sin``, ``cos``, ``tan`` and ``atan2`` one element at a
time (about 10-20 ns each on the 2-core benchmark machine, against ~1 ns for a
multiply-add). In a vmap-batched sweep they are a large part of the per-point work:
the association evaluates ``atan2`` for every landmark slot of every point, the
motion model ``sin``, ``cos`` and ``tan`` at every prediction. The versions here
are plain elementwise arithmetic that XLA fuses and vectorises:

* ``sincos``: Cody-Waite reduction by pi/2 (pi/2 split into three parts), then the
  Taylor series of sin and cos on [-pi/4, pi/4] (through x^17 and x^18; the first
  omitted term is below 1e-19) and the quadrant's signs;
* ``atan2``: |y|/|x| or its inverse in [0, 1], reduced to |t| <= tan(pi/32) about the
  nearest of tan(k pi/16), k = 0..4, then the Taylor series of atan through t^17.

Accuracy (tests/models/test_fastmath.py, against NumPy): a few units in the last place for
|x| up to 1e4 (sincos) and for all finite (y, x) with x, y not both zero (atan2).
Derivatives are the exact ones (``custom_jvp``: d sin = cos, ...), evaluated with
the same functions. ``atan2(0, 0)`` is 0, as in NumPy; signed zeros are not
distinguished (``atan2(-0, -1)`` is +pi).

Shapes: elementwise, any shape; float dtypes (float32 runs the same arithmetic).
"""

from __future__ import annotations

import math
from fractions import Fraction

import jax
import jax.numpy as jnp

# pi to 50 digits (a constant, not a computation): the source of the exact split below.
_PI = Fraction("3.14159265358979323846264338327950288419716939937510")


def _split(x: Fraction, bits=(33, 33)):
    """x as a sum of floats: leading parts with ``bits`` significant bits, then the rest."""
    parts = []
    for b in bits:
        e = math.frexp(float(x))[1]
        scale = Fraction(2) ** (e - b)
        p = Fraction(round(x / scale)) * scale
        parts.append(float(p))
        x -= p
    parts.append(float(x))
    return tuple(parts)


# pi/2 = _C1 + _C2 + _C3; k * _C1 and k * _C2 are exact for |k| < 2^20.
_C1, _C2, _C3 = _split(_PI / 2)
_TWO_OVER_PI = float(2 / _PI)
_HALF_PI = float(_PI / 2)
_PI_F = float(_PI)

_SIN = tuple((-1) ** n / math.factorial(2 * n + 1) for n in range(1, 9))  # x^3 ... x^17
_COS = tuple((-1) ** n / math.factorial(2 * n) for n in range(2, 10))  # x^4 ... x^18
_ATAN = tuple((-1) ** n / (2 * n + 1) for n in range(1, 9))  # t^3 ... t^17

# atan(t) = atan(c_k) + atan((t - c_k) / (1 + c_k t)) about c_k = tan(k pi/16), k = 0..4;
# c_k is chosen when t is above tan((2k - 1) pi/32), so the reduced |t'| <= tan(pi/32).
_CK = tuple(math.tan(k * math.pi / 16) for k in range(5))
_ATAN_CK = tuple(math.atan(c) for c in _CK)  # atan of the rounded c_k itself
_EDGES = tuple(math.tan((2 * k - 1) * math.pi / 32) for k in range(1, 5))


def _horner(z, coeffs):
    acc = jnp.full_like(z, coeffs[-1])
    for c in reversed(coeffs[:-1]):
        acc = acc * z + c
    return acc


def _sincos_raw(x):
    k = jnp.round(x * _TWO_OVER_PI)
    r = ((x - k * _C1) - k * _C2) - k * _C3  # in [-pi/4, pi/4]
    z = r * r
    s = r + r * z * _horner(z, _SIN)
    c = (1.0 - 0.5 * z) + z * z * _horner(z, _COS)
    q = jnp.bitwise_and(k.astype(jnp.int32), 3)  # quadrant (two's complement: -1 -> 3)
    sin = jnp.where(q == 0, s, jnp.where(q == 1, c, jnp.where(q == 2, -s, -c)))
    cos = jnp.where(q == 0, c, jnp.where(q == 1, -s, jnp.where(q == 2, -c, s)))
    return sin, cos


@jax.custom_jvp
def sincos(x):
    """(sin x, cos x), elementwise."""
    return _sincos_raw(x)


@sincos.defjvp
def _sincos_jvp(primals, tangents):
    (x,), (dx,) = primals, tangents
    s, c = _sincos_raw(x)
    return (s, c), (c * dx, -s * dx)


def sin(x):
    """sin x (see :func:`sincos`)."""
    return sincos(x)[0]


def cos(x):
    """cos x (see :func:`sincos`)."""
    return sincos(x)[1]


def tan(x):
    """tan x = sin x / cos x."""
    s, c = sincos(x)
    return s / c


def _atan2_raw(y, x):
    ax, ay = jnp.abs(x), jnp.abs(y)
    mx, mn = jnp.maximum(ax, ay), jnp.minimum(ax, ay)
    t = jnp.where(mx > 0, mn / jnp.where(mx > 0, mx, 1.0), 0.0)  # in [0, 1]
    c = jnp.zeros_like(t)
    base = jnp.zeros_like(t)
    for edge, ck, ak in zip(_EDGES, _CK[1:], _ATAN_CK[1:]):
        above = t > edge
        c = jnp.where(above, ck, c)
        base = jnp.where(above, ak, base)
    u = (t - c) / (1.0 + c * t)  # |u| <= tan(pi/32)
    a = base + (u + u * (u * u) * _horner(u * u, _ATAN))  # atan(t) in [0, pi/4]
    a = jnp.where(ay > ax, _HALF_PI - a, a)
    a = jnp.where(x < 0, _PI_F - a, a)
    return jnp.where(y < 0, -a, a)


@jax.custom_jvp
def atan2(y, x):
    """The angle of (x, y) in [-pi, pi], elementwise (as ``jnp.arctan2``)."""
    return _atan2_raw(y, x)


@atan2.defjvp
def _atan2_jvp(primals, tangents):
    (y, x), (dy, dx) = primals, tangents
    q = x * x + y * y
    return _atan2_raw(y, x), (x * dy - y * dx) / q

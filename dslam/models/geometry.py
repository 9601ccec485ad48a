"""Angle helpers shared by every model (JAX)."""

import jax.numpy as jnp

PI = jnp.pi


def wrap_angle(a):
    """Wrap angles to [-pi, pi) elementwise; gradient 1 everywhere."""
    return (a + jnp.pi) % (2.0 * jnp.pi) - jnp.pi


def rot2(phi):
    """(..., 2, 2) rotation matrices for angles ``phi`` (...)."""
    c, s = jnp.cos(phi), jnp.sin(phi)
    return jnp.stack([jnp.stack([c, -s], -1), jnp.stack([s, c], -1)], -2)

"""NumPy pytrees -> device (JAX) arrays: the one converter every layer uses.

:func:`to_device` maps the array leaves of any pytree (a :class:`~dslam.data.stream.Steps`,
the grouped stream of :mod:`dslam.filter.groups`, a :class:`~dslam.learn.losses.Truth`, with
any leading batch axes): floating arrays to ``dtype``, integer arrays to int32, booleans stay
boolean. ``None`` fields stay ``None``, and non-array leaves (a Python ``int`` such as a
stream's ``max_obs``, a name) are kept as they are: they are static structure, not data.

:func:`enable_x64` is the one place that switches on JAX's float64 mode; ``import dslam``
calls it, so that a float64 config gets float64 arrays whoever builds them (float32 configs
cast explicitly and are unaffected).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np


def enable_x64() -> None:
    """Switch on ``jax_enable_x64`` (float64 arrays); float32 runs cast to float32 explicitly."""
    jax.config.update("jax_enable_x64", True)


def _leaf(a, dtype):
    if not isinstance(a, (np.ndarray, np.generic, jax.Array)):
        return a  # static: Python scalars, strings
    kind = np.dtype(a.dtype).kind
    if kind == "f":
        return jnp.asarray(a, dtype)
    if kind == "b":
        return jnp.asarray(a, bool)
    if kind in "iu":
        return jnp.asarray(a, jnp.int32)
    raise TypeError(f"to_device: cannot put an array of dtype {a.dtype} on the device")


def to_device(tree, dtype):
    """``tree`` with its NumPy (or JAX) arrays as JAX arrays, floats in ``dtype`` (see the module)."""
    return jax.tree_util.tree_map(lambda a: _leaf(a, dtype), tree)

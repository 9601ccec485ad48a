"""NumPy pytrees -> device (JAX) arrays: the one converter every layer uses.

:func:`to_device` maps the array leaves of any pytree (a :class:`~dslam.data.stream.Steps`,
the grouped stream of :mod:`dslam.filter.groups`, a :class:`~dslam.learn.losses.Truth`, with
any leading batch axes): floating arrays to ``dtype``, integer arrays to int32, booleans stay
boolean. ``None`` fields stay ``None``, and non-array leaves (a Python ``int`` such as a
stream's ``max_obs``, a name) are kept as they are: they are static structure, not data.

:func:`enable_x64` is the one place that switches on JAX's float64 mode; ``import dslam``
calls it, so that a float64 config gets float64 arrays whoever builds them (float32 configs
cast explicitly and are unaffected).

:func:`keep_heap_memory` (also called by ``import dslam``) tunes glibc's allocator so that
XLA:CPU's large per-call buffers are reused instead of being mapped afresh and page-faulted in
on every call (see its docstring).
"""

from __future__ import annotations

import ctypes
import os
import platform

import jax
import jax.numpy as jnp
import numpy as np


def enable_x64() -> None:
    """Switch on ``jax_enable_x64`` (float64 arrays); float32 runs cast to float32 explicitly."""
    jax.config.update("jax_enable_x64", True)


#: Set to 0 to leave glibc's allocator settings alone (see :func:`keep_heap_memory`).
MALLOC_ENV = "DSLAM_MALLOC_TUNING"
# glibc mallopt parameters (malloc.h)
_M_TRIM_THRESHOLD, _M_MMAP_MAX, _M_ARENA_MAX = -1, -4, -8


def keep_heap_memory() -> bool:
    """Make glibc keep freed memory for reuse (Linux with glibc only; a no-op elsewhere, or
    with ``DSLAM_MALLOC_TUNING=0``). Returns whether the settings were applied.

    XLA:CPU allocates every execution's buffers afresh and frees them after the call. glibc
    serves a block over 32 MB (and any over 64 MB asked for by a worker thread, which has
    its own arena) with a fresh ``mmap`` and unmaps it on ``free``, so each call page-faults
    its whole working set in again: the value_and_grad of a 1500 s UTIAS run (Dataset1 robot 1)
    asks for a 133 MB block per call and spent a fifth of its time in the kernel doing so. Settings:
    one arena for all threads (``M_ARENA_MAX`` 1), blocks from the heap, never from ``mmap``
    (``M_MMAP_MAX`` 0; glibc still maps when the heap cannot grow), and freed memory kept
    (``M_TRIM_THRESHOLD`` 2 GiB). The process's resident size then stays near its peak.
    Call it before JAX runs its first computation: a thread that already has an arena keeps it.
    """
    if os.environ.get(MALLOC_ENV, "1").strip() == "0":
        return False
    if platform.system() != "Linux" or platform.libc_ver()[0] != "glibc":
        return False
    try:
        libc = ctypes.CDLL(None)
        mallopt = libc.mallopt
    except (OSError, AttributeError):
        return False
    mallopt.argtypes, mallopt.restype = (ctypes.c_int, ctypes.c_int), ctypes.c_int
    ok = [mallopt(_M_ARENA_MAX, 1), mallopt(_M_MMAP_MAX, 0), mallopt(_M_TRIM_THRESHOLD, 2**31 - 1)]
    return all(r == 1 for r in ok)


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

"""dslam.device.keep_heap_memory: XLA:CPU's large per-call buffers are reused, not page-faulted in anew."""

import os
import platform
import subprocess
import sys
import textwrap

import pytest

from dslam import device

# A jitted call with a 96 MB intermediate (the product, a temporary buffer of the call): prints the
# minor page faults of 16 calls after the first.
PROBE = textwrap.dedent(
    """
    import resource
    import dslam  # noqa: F401  (applies the allocator settings unless DSLAM_MALLOC_TUNING=0)
    import jax
    import jax.numpy as jnp

    x = jnp.linspace(0.0, 1.0, 12_000_000).reshape(-1, 8)
    w = jnp.linspace(-1.0, 1.0, 64).reshape(8, 8)
    f = jax.jit(lambda a: jnp.sum(jnp.sin(a @ w)))
    f(x).block_until_ready()
    faults = []
    for _ in range(16):
        r0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
        f(x).block_until_ready()
        faults.append(resource.getrusage(resource.RUSAGE_SELF).ru_minflt - r0)
    print(sum(faults))
    """
)


def test_the_settings_can_be_switched_off(monkeypatch):
    monkeypatch.setenv(device.MALLOC_ENV, "0")
    assert device.keep_heap_memory() is False


def _faults(tuning: str) -> int:
    env = dict(os.environ, **{device.MALLOC_ENV: tuning})
    out = subprocess.run([sys.executable, "-c", PROBE], env=env, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    return int(out.stdout.strip().splitlines()[-1])


@pytest.mark.skipif(platform.system() != "Linux" or platform.libc_ver()[0] != "glibc", reason="glibc's allocator only")
def test_repeated_calls_reuse_their_memory():
    """Without the settings every call maps its 96 MB temporary afresh (about 23,000 page faults);
    with them the freed block mostly comes back from the heap (measured: 3 to 5 of the 16 calls
    still fault it in, when the heap has to grow), so the calls fault far less."""
    assert device.keep_heap_memory() is True
    off, on = _faults("0"), _faults("1")
    assert off > 16 * 20_000, off  # the probe does allocate large blocks every call
    assert on < 0.6 * off, (on, off)

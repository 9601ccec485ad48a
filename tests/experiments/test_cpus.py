"""CPU pinning for XLA (dslam.experiments.cpus)."""

import os
import subprocess
import sys

import pytest

from dslam.experiments.cpus import parse_cpus, pin_cpus


def test_parse_cpus():
    assert parse_cpus("all") is None and parse_cpus("") is None and parse_cpus("0") is None
    assert parse_cpus("2") == 2 and parse_cpus(" 1 ") == 1
    for bad in ("-1", "two", "1.5"):
        with pytest.raises(ValueError, match="DSLAM_CPUS"):
            parse_cpus(bad)


@pytest.mark.skipif(
    not hasattr(os, "sched_setaffinity") or len(os.sched_getaffinity(0)) < 2,
    reason="needs 2 allowed CPUs: with one, pin_cpus('1') changes nothing anyway",
)
def test_pin_is_skipped_once_jax_runs():
    import jax

    jax.numpy.zeros(1).block_until_ready()  # the backend is initialised
    before = os.sched_getaffinity(0) if hasattr(os, "sched_getaffinity") else None
    assert pin_cpus("1", environ={}) is None
    if before is not None:
        assert os.sched_getaffinity(0) == before


@pytest.mark.skipif(
    not hasattr(os, "sched_setaffinity") or len(os.sched_getaffinity(0)) < 2, reason="needs Linux and at least 2 CPUs"
)
def test_pin_in_fresh_process():
    code = (
        "import os; from dslam.experiments.cpus import pin_cpus; c = pin_cpus('2'); "
        "print(c, sorted(os.sched_getaffinity(0)))"
    )
    env = dict(os.environ, DSLAM_CPUS="1")
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    cpus, allowed = out.stdout.strip().split("] [")
    assert cpus.count(",") == 0 and allowed.count(",") == 0  # the env var wins: one CPU
    env["DSLAM_CPUS"] = "all"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert out.stdout.startswith("None")

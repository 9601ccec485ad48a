"""Worker processes for sweeps: pinning, results, errors, and sweeps on workers equal in-process ones."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from dslam.experiments import sweep as sw
from dslam.experiments.cpus import allowed_cpus
from dslam.experiments.workers import WorkerError, WorkerPool

from test_sweep_run import RESUME_SWEEP as SWEEP, assert_rows_close, write_sweep  # noqa: E402 (shared helpers)

pytestmark = pytest.mark.slow  # worker processes for sweeps

ROOT_DIR = Path(__file__).resolve().parents[2]
needs_affinity = pytest.mark.skipif(not hasattr(os, "sched_getaffinity"), reason="needs Linux CPU affinity")


@needs_affinity
def test_pool_pins_each_worker_to_its_cpu_and_returns_every_result():
    cpus = allowed_cpus()
    with WorkerPool(2, cpus=[cpus[0], cpus[-1]]) as pool:
        assert pool.size == 2 and pool.cpus == [cpus[0], cpus[-1]]
        # the first task of each worker is dispatched to it in order (worker w gets task w), so
        # two tasks report the two workers' affinities, in completion order
        first = list(pool.map(os.sched_getaffinity, [(0,)] * 2))
        got = list(pool.map(os.sched_getaffinity, [(0,)] * 4))
    assert all(len(a) == 1 for a in first + got)  # one CPU each
    assert sorted(next(iter(a)) for a in first) == sorted([cpus[0], cpus[-1]])
    assert len(got) == 4 and {next(iter(a)) for a in got} <= {cpus[0], cpus[-1]}


def test_a_failing_task_raises_with_the_workers_traceback():
    with WorkerPool(1) as pool:
        with pytest.raises(WorkerError, match=r"(?s)task 1 failed in worker 0.*ValueError: invalid literal"):
            list(pool.map(int, [("7",), ("not a number",), ("9",)]))


def test_pool_rejects_zero_workers():
    with pytest.raises(ValueError, match="at least 1"):
        WorkerPool(0)


def test_sweep_on_two_workers_equals_in_process_and_resumes(tmp_path):
    spec = sw.load_sweep(write_sweep(tmp_path, SWEEP))
    sw._EVALUATORS.clear()
    ref = sw.run_sweep(spec, out_dir=tmp_path / "one", progress=False, plots=False)
    assert ref.evaluated == 12 and ref.chunks == 4

    out = tmp_path / "workers"
    part = sw.run_sweep(spec, out_dir=out, progress=False, plots=False, workers=2, max_points=5)
    assert part.evaluated == 5 and part.stopped_early
    rest = sw.run_sweep(spec, out_dir=out, progress=False, plots=False, workers=2)
    assert rest.skipped == 5 and rest.evaluated == 7 and rest.best["complete"]
    assert rest.info["workers"] == 2

    cols_a, rows_a = sw.read_points_csv(tmp_path / "one" / "points.csv")
    cols_b, rows_b = sw.read_points_csv(out / "points.csv")
    assert cols_a == cols_b
    # the same batch size, but the workers compile with xla_cpu_tuning()'s flags and this process
    # without them: equal here to the last bit, to rounding on another CPU
    assert_rows_close(rows_b, rows_a)


def test_workers_refuse_training_sweeps_and_report_worker_errors(tmp_path, monkeypatch):
    train = sw.load_sweep(
        write_sweep(
            tmp_path,
            """
        name: t
        params:
          train.lr: [0.01, 0.02]
    """,
        )
    )
    with pytest.raises(sw.SweepError, match="training sweep"):
        sw.run_sweep(train, out_dir=tmp_path / "t", progress=False, workers=2)

    # the car park with no files under the data root: the loader's error comes back from the worker
    monkeypatch.setenv("DSLAM_DATA", str(tmp_path / "empty"))
    spec = sw.load_sweep(
        write_sweep(
            tmp_path,
            """
        name: missing
        data: carpark
        params:
          noise.range_std_m: [0.05, 0.1]
    """,
        )
    )
    with pytest.raises(sw.SweepError, match=r"(?s)failed in worker.*carpark"):
        sw.run_sweep(spec, out_dir=tmp_path / "m", progress=False, workers=2)


def test_cli_workers_argument():
    import argparse

    from dslam.experiments.sweep_cli import _workers, _workers_arg

    assert _workers_arg("3") == 3 and _workers_arg("all") == "all"
    for bad in ("0", "-2", "two"):
        with pytest.raises(argparse.ArgumentTypeError, match="positive number of worker processes"):
            _workers_arg(bad)
    assert _workers(None) is None and _workers(2) == 2
    assert _workers("all") == max(1, len(allowed_cpus()))


def test_a_worker_loads_a_groups_data_once_and_compiles_once(tmp_path, monkeypatch):
    """The group dispatch with an in-process stand-in for the pool (one worker): the data and
    the compiled evaluator of a group are kept between its chunks."""
    from dslam.experiments.sweep import runner as run  # the module whose load_data the workers call

    class InProcessPool:
        size, cpus = 1, [None]

        def map(self, fn, arg_tuples):
            return (fn(*a) for a in arg_tuples)

    spec = sw.load_sweep(write_sweep(tmp_path, SWEEP))
    label, gpoints = next(iter(sw.group_points(sw.expand(spec)).items()))
    loads = []
    real = run.load_data
    monkeypatch.setattr(run, "load_data", lambda cfg, *a, **k: loads.append(1) or real(cfg, *a, **k))
    sw._EVALUATORS.clear()
    sw._WORKER_DATA.clear()
    stats, rows = {"compiles": 0, "chunks": 0}, []
    sw._run_group_on_workers(spec, label, gpoints, 4, InProcessPool(), stats, rows.extend, lambda *_: None)
    assert len(gpoints) == 6 and stats == {"compiles": 1, "chunks": 2} and len(loads) == 1
    assert sorted(int(r["point"]) for r in rows) == [p.index for p in gpoints]


CTRL_C_SCRIPT = r"""
import signal, sys
signal.signal(signal.SIGINT, signal.default_int_handler)  # a background job may start with SIGINT ignored
from dslam.cli import main
sys.exit(main(sys.argv[1:]))
"""


@needs_affinity
def test_ctrl_c_stops_workers_keeps_finished_chunks_and_a_rerun_completes(tmp_path):
    """Ctrl-C (SIGINT to the whole process group, as a terminal sends it) during a worker sweep:
    exit 130 with a message, no worker left, the finished chunks kept; the same command resumes."""
    import signal
    import subprocess
    import sys
    import time

    # 24 points in chunks of 2 on 60 s runs: after the compile the chunks are quick, and with 12
    # points of 10 s the whole sweep could end between the first points.csv and the signal
    body = (
        SWEEP.replace("set: [sim.duration_s=10]", "set: [sim.duration_s=60]")
        .replace("points_per_chunk: 4", "points_per_chunk: 2")
        .replace("seeds: [0, 1]", "seeds: [0, 1, 2, 3]")
    )
    n_points = 24
    sweep_file = write_sweep(tmp_path, body)
    out = tmp_path / "out"
    cmd = [
        sys.executable,
        "-c",
        CTRL_C_SCRIPT,
        "sweep",
        str(sweep_file),
        "--out",
        str(out),
        "--workers",
        "2",
        "--no-progress",
    ]
    proc = subprocess.Popen(
        cmd, cwd=ROOT_DIR, start_new_session=True, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    csv_path = out / "points.csv"
    deadline = time.time() + 240
    while time.time() < deadline and proc.poll() is None and not csv_path.exists():
        time.sleep(0.2)
    assert proc.poll() is None, "the sweep ended before it could be interrupted: " + proc.stderr.read()[-2000:]
    os.killpg(proc.pid, signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err[-3000:]
    kept = len(sw.read_points_csv(csv_path)[1])
    assert 1 <= kept < n_points and f"interrupted; {kept} point(s) are in" in err
    for _ in range(50):  # multiprocessing's resource tracker exits once its pipe closes
        alive = subprocess.run(["pgrep", "-a", "-g", str(proc.pid)], capture_output=True, text=True).stdout
        if not alive.strip():
            break
        time.sleep(0.2)
    assert not alive.strip(), f"processes left in the sweep's group:\n{alive}"

    rc = subprocess.run(cmd, cwd=ROOT_DIR, capture_output=True, text=True, timeout=300)
    assert rc.returncode == 0, rc.stderr[-3000:]
    assert len(sw.read_points_csv(csv_path)[1]) == n_points

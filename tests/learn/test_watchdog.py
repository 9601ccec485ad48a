"""Stalled-training detection (dslam.learn.watchdog) and ``dslam train --stall-timeout /
--restarts``: a training that hangs (here: a validation run that sleeps) stops with exit
status 75 and an intact checkpoint, and the supervised run restarts it with --resume and
ends with the numbers of an uninterrupted run."""

from __future__ import annotations

import csv
import os
import subprocess
import sys
import textwrap
import time


import pytest  # noqa: E402

from dslam.cli import main  # noqa: E402
from dslam.config import load_config  # noqa: E402
from dslam.learn import checkpoint as ckpt  # noqa: E402
from dslam.learn import cli as learn_cli  # noqa: E402
from dslam.learn import train as train_mod  # noqa: E402
from dslam.learn.watchdog import COMPILE_SLACK, EXIT_STALLED, Heartbeat, Watchdog, supervise  # noqa: E402
from helpers_sim import learn_config_text  # noqa: E402

pytestmark = pytest.mark.slow  # trainings in subprocesses made to hang

# A step or a validation run of this config takes well under a second. The compiles (10-13 s in
# a fresh process on a lightly loaded 2-core machine, over 25 s in a loaded CI run) are silences
# the watchdog allows COMPILE_SLACK times this. The children share a compilation cache
# (cache_env), so only the first one compiles cold.
STALL_S = 15.0
# A child `dslam train` whose N-th validation run sleeps (once: a marker file records it).
HANGING_CHILD = textwrap.dedent("""
    import os, sys, time
    import dslam.learn.loop as t
    marker, nth = sys.argv[1], int(sys.argv[2])
    real, calls = t.validate, [0]
    def validate(*a, **k):
        calls[0] += 1
        if calls[0] == nth and not os.path.exists(marker):
            open(marker, "w").close()
            time.sleep(600)
        return real(*a, **k)
    t.validate = validate
    from dslam.cli import main
    sys.exit(main(sys.argv[3:]))
""")


def test_watchdog_fires_once_after_silence_and_not_while_beating():
    hb = Heartbeat()
    got = []
    with Watchdog(hb, 0.3, got.append, resume_hint="HINT", poll_s=0.02) as wd:
        t0 = time.monotonic()
        while time.monotonic() - t0 < 0.8:
            hb.beat("epoch 7, window 2 of 5")
            time.sleep(0.02)
        assert got == [] and not wd.fired
        time.sleep(1.0)
    assert len(got) == 1 and wd.fired
    assert "no training progress for 0.3 s" in got[0] and "epoch 7, window 2 of 5" in got[0] and "HINT" in got[0]


def test_a_compile_may_be_silent_for_longer(tmp_path):
    """After a ``(compiling)`` beat the allowed silence is COMPILE_SLACK times the timeout, in
    the process (Watchdog) and in the heartbeat file that a supervising parent reads."""
    assert COMPILE_SLACK >= 2
    hb = Heartbeat(str(tmp_path / "beat"))
    got = []
    with Watchdog(hb, 0.3, got.append, poll_s=0.02) as wd:
        hb.beat("epoch 1, batch 1 of 3 (compiling)")
        assert (tmp_path / "beat").read_text().strip() == f"{COMPILE_SLACK:g}"
        time.sleep(0.3 * COMPILE_SLACK * 0.6)
        assert got == [] and not wd.fired  # longer than the timeout, shorter than the slack
        hb.beat("epoch 1, batch 2 of 3")
        assert (tmp_path / "beat").read_text().strip() == "1"  # written at once: the slack changed
        time.sleep(0.3 * 3)
    assert len(got) == 1 and "no training progress for 0.3 s" in got[0] and "batch 2 of 3" in got[0]
    got.clear()  # a compile that outlasts its slack is a stall too, reported with its allowance
    with Watchdog(hb, 0.3, got.append, poll_s=0.02):
        hb.beat("validation after epoch 1 (compiling)")
        time.sleep(0.3 * COMPILE_SLACK + 1.0)
    assert len(got) == 1 and f"no training progress for {0.3 * COMPILE_SLACK:g} s" in got[0]
    assert "(last: validation after epoch 1 (compiling))" in got[0]
    # the parent: a child whose heartbeat file says a compile runs (as Heartbeat writes it) and
    # that stays silent longer than the timeout is not killed; one silent after a plain beat is
    for slack, killed in ((f"{COMPILE_SLACK:g}", False), ("1", True)):
        code = f"import sys, time; open(sys.argv[1], 'w').write('{slack}\\n'); time.sleep(2.0)"
        logs = []
        rc = supervise(
            lambda r, hbp: [sys.executable, "-c", code, hbp],
            restarts=0,
            timeout_s=1.0,
            can_resume=lambda: False,
            heartbeat_path=str(tmp_path / "b_sup"),
            log=logs.append,
            poll_s=0.1,
        )
        assert (rc == EXIT_STALLED) is killed, (slack, rc, logs)


def test_supervise_kills_a_silent_child_and_restarts_it(tmp_path):
    """Attempt 1 beats once and hangs; it is killed; attempt 2 (resume=True, as can_resume says)
    finishes. A child that keeps exiting 75 uses up the restarts."""
    seen = []

    def argv(resume, hb):
        seen.append(resume)
        code = "import time; time.sleep(60)" if len(seen) == 1 else "import sys; sys.exit(0)"
        return [sys.executable, "-c", code]

    logs = []
    t0 = time.time()
    rc = supervise(
        argv,
        restarts=2,
        timeout_s=1.0,
        can_resume=lambda: True,
        heartbeat_path=str(tmp_path / "beat"),
        log=logs.append,
        poll_s=0.1,
    )
    assert rc == 0 and seen == [False, True] and time.time() - t0 < 30
    assert any("stalled" in m for m in logs) and any("restart 1 of 2 with --resume" in m for m in logs)
    seen.clear()
    rc = supervise(
        lambda r, hb: seen.append(r) or [sys.executable, "-c", f"import sys; sys.exit({EXIT_STALLED})"],
        restarts=1,
        timeout_s=30.0,
        can_resume=lambda: False,
        heartbeat_path=str(tmp_path / "b2"),
        log=logs.append,
        poll_s=0.05,
    )
    assert rc == EXIT_STALLED and seen == [False, False] and "no restarts left" in logs[-1]
    seen.clear()  # a run started with --resume resumes the first time too
    rc = supervise(
        lambda r, hb: seen.append(r) or [sys.executable, "-c", "pass"],
        restarts=1,
        timeout_s=30.0,
        can_resume=lambda: False,
        heartbeat_path=str(tmp_path / "b3"),
        log=logs.append,
        poll_s=0.05,
        resume=True,
    )
    assert rc == 0 and seen == [True]


def _history(path):
    with open(path) as f:
        return [
            {k: float(v) for k, v in r.items() if k in ("train_loss", "val_loss", "steer_bias")}
            for r in csv.DictReader(f)
        ]


def test_stalled_training_exits_75_and_the_supervised_run_resumes_it_exactly(tmp_path, monkeypatch, capsys):
    cfg_path = tmp_path / "wd.yaml"
    cfg_path.write_text(learn_config_text("watchdog_test", 3))
    ref = train_mod.train(load_config(str(cfg_path)), out_dir=tmp_path / "ref", log=lambda *a: None)
    out = tmp_path / "run"
    script = tmp_path / "hang.py"
    script.write_text(HANGING_CHILD)
    args = ["train", str(cfg_path), "--out", str(out)]
    cache_env = {
        "JAX_COMPILATION_CACHE_DIR": str(tmp_path / "xla_cache"),
        "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0",
    }
    for k, v in cache_env.items():  # read by the children's JAX at import; this process's is up
        monkeypatch.setenv(k, v)
    # 1. in-process watchdog: the second validation hangs -> exit 75, epoch 1's checkpoint intact
    p = subprocess.run(
        [sys.executable, str(script), str(tmp_path / "m1"), "2", *args, "--stall-timeout", str(STALL_S)],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert p.returncode == EXIT_STALLED, p.stderr[-2000:]
    assert "stalled" in p.stderr and "validation after epoch 2" in p.stderr and "--resume" in p.stderr
    assert ckpt.read_header(out / "last.eqx")[0]["epoch"] == 1
    # 2. supervised: the child's own watchdog is off, so only the parent's heartbeat check can
    #    catch its hang (the second validation of the resumed child, after epoch 3; its first,
    #    after epoch 2, compiles and has the longer allowance)
    real_argv = learn_cli._child_argv

    def child_argv(a, resume, hb):
        cmd = real_argv(a, resume, hb)[3:]  # drop "python -m dslam.cli"
        cmd[cmd.index("--stall-timeout") + 1] = "0"
        return [sys.executable, str(script), str(tmp_path / "m2"), "2", *cmd]

    monkeypatch.setattr(learn_cli, "_child_argv", child_argv)
    capsys.readouterr()
    rc = main(args + ["--resume", "--stall-timeout", str(STALL_S), "--restarts", "1"])
    err = capsys.readouterr().err
    assert rc == 0, err
    assert (tmp_path / "m2").exists() and "killed" in err and "restart 1 of 1 with --resume" in err
    got, want = (
        _history(out / "train_log.csv"),
        [{k: r[k] for k in ("train_loss", "val_loss", "steer_bias")} for r in ref["history"]],
    )
    assert len(got) == 3
    for a, b in zip(got, want):
        for k in a:
            assert a[k] == pytest.approx(b[k], rel=1e-9, abs=1e-12), (k, a, b)


def test_restart_options_are_checked(tmp_path, capsys):
    cfg = os.path.abspath("configs/sim_learn.yaml")
    assert main(["train", cfg, "--out", str(tmp_path), "--restarts", "1", "--stall-timeout", "0"]) == 2
    assert "--restarts needs a --stall-timeout" in capsys.readouterr().err
    assert main(["train", cfg, "--out", str(tmp_path), "--stall-timeout", "-1"]) == 2

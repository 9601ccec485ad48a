"""dslam.io: load_module (how the scripts load one another) and command_line (what a report records)."""

from __future__ import annotations

import pytest

from dslam.io import load_module


def test_a_file_is_executed_once_and_the_same_module_returned(tmp_path):
    f = tmp_path / "counter_script.py"
    f.write_text("import builtins\nbuiltins._dslam_loads = getattr(builtins, '_dslam_loads', 0) + 1\nX = 41\n")
    import builtins

    before = getattr(builtins, "_dslam_loads", 0)
    a = load_module(f)
    b = load_module(tmp_path / "." / "counter_script.py")  # the same file, another spelling
    assert a is b and a.X == 41 and builtins._dslam_loads == before + 1
    other = tmp_path / "sub"
    other.mkdir()
    (other / "counter_script.py").write_text("X = 7\n")  # same name, other folder: its own module
    assert load_module(other / "counter_script.py").X == 7


def test_a_missing_or_failing_file_is_an_error_and_not_cached(tmp_path):
    with pytest.raises(FileNotFoundError, match="nowhere.py"):
        load_module(tmp_path / "nowhere.py")
    bad = tmp_path / "bad_script.py"
    bad.write_text("raise RuntimeError('broken')\n")
    with pytest.raises(RuntimeError, match="broken"):
        load_module(bad)
    bad.write_text("Y = 1\n")
    assert load_module(bad).Y == 1  # the failed load was not kept


def test_command_line_quotes_what_a_shell_would_split():
    """A report's recorded command runs when pasted: arguments with spaces or parentheses are
    quoted, plain ones are left as they are (so older reports' commands read the same)."""
    import shlex
    import subprocess

    from dslam.io import command_line

    argv = ["results/a", "--labels", "robot 1 (fold 1)", "robot 5 (fold 5, the config)", "--out", "x.md"]
    cmd = command_line("python scripts/studies/nees_profile.py", argv)
    assert cmd == (
        "python scripts/studies/nees_profile.py results/a --labels 'robot 1 (fold 1)' "
        "'robot 5 (fold 5, the config)' --out x.md"
    )
    assert shlex.split(cmd)[2:] == argv
    echoed = subprocess.run(
        ["bash", "-c", "printf '%s\\n' " + cmd.split(" ", 2)[2]], capture_output=True, text=True, check=True
    ).stdout.splitlines()
    assert echoed == argv
    assert command_line("python scripts/x.py", []) == "python scripts/x.py"

"""The README's Python example runs as it is printed (issue 27): the first ```python block of
README.md is run in a fresh interpreter from the repository root, and must finish without error
and print a finite ATE and a finite gradient."""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def first_python_block(text: str):
    """The code of the first fenced ```python block of ``text``, or None."""
    m = re.search(r"^```python[ \t]*\n(.*?)^```[ \t]*$", text, flags=re.S | re.M)
    return None if m is None else m.group(1)


def test_the_block_finder_reads_the_first_python_block_only():
    text = "intro\n```bash\nls\n```\n```python\nprint(1)\nx = 2\n```\n```python\nprint(3)\n```\n"
    assert first_python_block(text) == "print(1)\nx = 2\n"
    assert first_python_block("```py\nprint(1)\n```\n") is None


def test_readme_python_example_runs(tmp_path):
    code = first_python_block((ROOT / "README.md").read_text(encoding="utf-8"))
    assert code is not None, "README.md must show the Python API example in a ```python block (issue 27)"
    env = dict(
        os.environ,
        PYTHONPATH=os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")]).rstrip(os.pathsep),
        MPLBACKEND="Agg",
    )
    script = tmp_path / "readme_example.py"
    script.write_text(code)
    proc = subprocess.run([sys.executable, str(script)], cwd=ROOT, env=env, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, f"the README example failed:\n{proc.stdout}\n{proc.stderr}"
    numbers = [float(x) for x in re.findall(r"-?\d+\.\d+(?:e[-+]?\d+)?", proc.stdout)]
    assert numbers and np.all(np.isfinite(numbers)), proc.stdout


def test_ci_runs_the_readmes_test_command():
    """.ci/run's pytest line is the one the README prints after its install (the brief: CI
    installs exactly as the README says and runs the README's test command)."""
    readme = (ROOT / "README.md").read_text(encoding="utf-8")
    ci = (ROOT / ".ci" / "run").read_text(encoding="utf-8")
    commands = re.findall(r"^python3 -m venv \.venv && (.*)$", readme, flags=re.M)
    tests = [c for c in commands if "pytest" in c]
    assert len(tests) == 1, f"README.md should print one test command, found {tests}"
    install, run = tests[0].split(" && ")[0], tests[0].split(" && ")[-1]
    lines = [line.strip() for line in ci.splitlines() if not line.strip().startswith("#")]
    assert install.replace(".venv/bin/pip install -e", ".venv/bin/pip install -q -e") in lines, (install, ci)
    pytest_args = run.split("-m pytest", 1)[1].strip()
    assert f".venv/bin/python -m pytest {pytest_args}" in lines, (pytest_args, ci)

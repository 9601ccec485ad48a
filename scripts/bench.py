"""The engine benchmark, kept at its old path: runs ``scripts/bench/bench.py`` with the same
arguments (``--config``, ``--set``, ``--repeats``, ``--out``, ...; see that file)."""

import runpy
import sys
from pathlib import Path

if __name__ == "__main__":
    target = Path(__file__).resolve().parent / "bench" / "bench.py"
    sys.argv[0] = str(target)
    runpy.run_path(str(target), run_name="__main__")

"""Write results/README.md: one row per study (study | question | command | verdict), read from
each study's results/studies/<name>/README.md (its "## Question", "## Command" and "## Verdict"
sections), so the index is never edited by hand.

    python scripts/results_index.py [--check]

``--check``: exit 1 (saying which) if results/README.md is not what this script writes now.
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
HEAD = """# Results

Every committed number has its command. The library's own runs (`dslam run` / `train` / `eval` of a
top-level config) write `results/<config name>/`; the thesis reproduction is `results/thesis/`
(`python scripts/reproduce_thesis.py`), the ablation `results/ablation.md` (`python scripts/ablation.py`),
the thesis ANN `results/thesis_ann.md` (`python scripts/thesis_ann.py`), the benchmarks `results/bench/`
(`scripts/bench/`). Each study is a folder under `results/studies/` with a README (question, the rule
fixed before it ran, result, verdict, command); its script is in `scripts/studies/`, its sweep files
in `configs/studies/<study>/`. Narrative: [docs/results.md](../docs/results.md).

This index is generated: `python scripts/results_index.py` (do not edit it by hand).

| study | question | command | verdict |
|---|---|---|---|
"""


def sections(text: str) -> dict:
    """``{heading: body}`` of a README's ``## `` sections (bodies stripped)."""
    parts = re.split(r"^## +(.+?)\s*$", text, flags=re.M)
    return {parts[i].strip(): parts[i + 1].strip() for i in range(1, len(parts) - 1, 2)}


def row(readme: Path) -> str:
    """One index row of a study's README; SystemExit naming the file and the missing section."""
    sec = sections(readme.read_text())
    missing = [k for k in ("Question", "Command", "Verdict") if not sec.get(k)]
    if missing:
        raise SystemExit(f"{readme}: section(s) {', '.join('## ' + k for k in missing)} missing or empty")
    command = next(
        (line.strip() for line in sec["Command"].splitlines() if line.strip() and not line.startswith("```")), ""
    )
    cell = lambda s: " ".join(s.split()).replace("|", "\\|")  # noqa: E731
    name = readme.parent.name
    return (
        f"| [{name}](studies/{name}/README.md) | {cell(sec['Question'])} | `{cell(command)}` | {cell(sec['Verdict'])} |"
    )


def index(results: Path) -> str:
    readmes = sorted((results / "studies").glob("*/README.md"))
    if not readmes:
        raise SystemExit(f"{results / 'studies'}: no study README.md found")
    return HEAD + "\n".join(row(r) for r in readmes) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--results", type=Path, default=ROOT / "results")
    ap.add_argument("--check", action="store_true", help="fail if results/README.md is out of date")
    args = ap.parse_args(argv)
    text, out = index(args.results), args.results / "README.md"
    if args.check:
        if not out.is_file() or out.read_text() != text:
            print(f"{out} is out of date: run `python scripts/results_index.py`", file=sys.stderr)
            return 1
        return 0
    from dslam.io import write_text

    write_text(out, text)
    print(f"wrote {out} ({text.count(chr(10)) - HEAD.count(chr(10))} studies)")
    return 0


if __name__ == "__main__":
    sys.exit(main())

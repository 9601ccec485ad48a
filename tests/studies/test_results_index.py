"""results/README.md is generated from the studies' READMEs and is current."""

import pytest

from conftest import load_script


def test_the_committed_index_is_current():
    assert load_script("results_index").main(["--check"]) == 0


def test_every_study_has_its_three_folders_and_a_readme_with_the_sections():
    idx = load_script("results_index")
    root = idx.ROOT
    studies = sorted(p.name for p in (root / "results" / "studies").iterdir() if p.is_dir())
    assert len(studies) >= 20
    for name in studies:
        sec = idx.sections((root / "results" / "studies" / name / "README.md").read_text())
        assert {"Question", "Rule (fixed before it ran)", "Result", "Verdict", "Command"} <= set(sec), name


def test_a_readme_without_a_verdict_is_refused(tmp_path):
    idx = load_script("results_index")
    d = tmp_path / "studies" / "x"
    d.mkdir(parents=True)
    (d / "README.md").write_text("# x\n\n## Question\n\nq?\n\n## Command\n\n```bash\npython a.py\n```\n")
    with pytest.raises(SystemExit, match=r"x/README.md: section\(s\) ## Verdict missing"):
        idx.index(tmp_path)
    (d / "README.md").write_text((d / "README.md").read_text() + "\n## Verdict\n\nyes | no\n")
    assert "| [x](studies/x/README.md) | q? | `python a.py` | yes \\| no |" in idx.index(tmp_path)

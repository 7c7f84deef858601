"""The committed REPORT.md and the README's results block are exactly what `make report`
computes from the committed JSON: no number or verdict in them is typed by hand."""

from __future__ import annotations

from ballbeam_mjx.config import REPO_ROOT
from ballbeam_mjx.experiments import report
from ballbeam_mjx.results import RESULTS_DIR


def test_committed_report_is_the_one_computed_from_the_json(tmp_path):
    assert report.build(RESULTS_DIR) == (RESULTS_DIR / "REPORT.md").read_text()


def test_readme_block_is_the_one_computed_from_the_json(tmp_path):
    for name in ("table1.json", "table2.json", "table3.json", "table4.json"):
        if (RESULTS_DIR / name).exists():
            (tmp_path / name).write_bytes((RESULTS_DIR / name).read_bytes())
    readme = tmp_path / "README.md"
    readme.write_text((REPO_ROOT / "README.md").read_text())
    report.write(tmp_path, readme=readme)
    assert readme.read_text() == (REPO_ROOT / "README.md").read_text()

"""The repository stands on its own: no tracked text file points outside it (the task's
shared folder, a folder of the machine it was built on, a temporary folder) or cites the
task description or the tracker by number instead of saying where the reason is
(docs/task.md). docs/task.md quotes the paper's numbers as published.py holds them, and
docs/layout.md names every module.

The patterns are assembled at run time, so this file does not match them itself."""

import re
import subprocess
import tempfile
from pathlib import Path

import pytest

from ballbeam_mjx.config import REPO_ROOT
from ballbeam_mjx.experiments import published, report

BINARY = {".png", ".gif", ".mp4", ".msgpack", ".npz", ".onnx", ".jpg", ".jpeg", ".tar", ".whl"}


def tracked_text_files() -> list[Path]:
    try:
        out = subprocess.run(["git", "ls-files", "-z"], cwd=REPO_ROOT, capture_output=True,
                             timeout=30)
    except (OSError, subprocess.TimeoutExpired):
        pytest.skip("git is not available")
    if out.returncode != 0:
        pytest.skip("not a git checkout (a copy without .git): no list of tracked files")
    paths = [REPO_ROOT / p for p in out.stdout.decode().split("\0") if p]
    return [p for p in paths if p.suffix.lower() not in BINARY and p.is_file()
            and p.resolve() != Path(__file__).resolve()]


def _absolute(prefix: str) -> str:
    """``prefix`` (a folder, ending in /) as the start of an absolute path, not the tail
    of a URL or of a relative path."""
    return r"(?<![\w.~$/-])" + re.escape(prefix)


def forbidden() -> dict[str, re.Pattern]:
    sep = "/"
    temp = {sep + "tmp" + sep, sep + "var" + sep + "tmp" + sep,
            tempfile.gettempdir().rstrip(sep) + sep}
    work = {sep + "work" + sep}  # the build machines' work folder
    if REPO_ROOT.parent != Path(REPO_ROOT.anchor):
        work.add(str(REPO_ROOT.parent).rstrip(sep) + sep)
    pats = {"the task's shared folder": re.escape(".." + sep + "shared"),
            "the task description": r"\b" + "SP" + r"EC\b",
            "a tracker number": r"\b[Ii]" + r"ssues? #?[0-9]"}
    pats.update({f"a path under {p}": _absolute(p) for p in sorted(temp | work)})
    return {what: re.compile(p) for what, p in pats.items()}


def test_no_tracked_file_points_outside_the_repository():
    pats = forbidden()
    bad = []
    for path in tracked_text_files():
        data = path.read_bytes()
        if b"\0" in data:
            continue  # binary
        for n, line in enumerate(data.decode("utf-8", "replace").splitlines(), 1):
            for what, pat in pats.items():
                if pat.search(line):
                    bad.append(f"{path.relative_to(REPO_ROOT)}:{n}: {what}: {line.strip()[:120]}")
    assert not bad, "\n".join(bad)


def test_the_patterns_catch_what_they_should():
    pats = forbidden()
    hits = lambda s: [w for w, p in pats.items() if p.search(s)]  # noqa: E731
    assert hits("see " + ".." + "/shared/x.md")
    assert hits("record " + "/" + "tmp" + "/x/paper.json")
    assert hits("results in " + str(REPO_ROOT.parent) + "/main/experiments")
    assert hits("(SP" + "EC section 3)") and hits("(iss" + "ue 26)")
    assert not hits("results in experiments/results; https://example.org" + "/tmp" + "/x; "
                    "issues/39103")


def _layout_entries(page: str, folder: str) -> str:
    """The lines under ``folder`` in docs/layout.md's tree (indented below it)."""
    layout = page.split("```", 2)[1].splitlines()
    at = next(i for i, line in enumerate(layout) if line.startswith(folder + " "))
    lines = []
    for line in layout[at + 1:]:
        if not line.startswith("  "):
            break
        lines.append(line)
    return "\n".join(lines)


def test_layout_page_names_every_module():
    """Under ballbeam_mjx/ every module (control/'s and design/'s too) as ``name.py``; under
    ballbeam_mjx/experiments/ every job by its bare name, as the layout writes them."""
    readme = (REPO_ROOT / "docs" / "layout.md").read_text()
    package = REPO_ROOT / "ballbeam_mjx"
    missing = []
    for folder, entries, suffix in (
            (package, "ballbeam_mjx/", r"\.py\b"),
            (package / "control", "ballbeam_mjx/", r"\.py\b"),
            (package / "design", "ballbeam_mjx/", r"\.py\b"),
            (package / "experiments", "ballbeam_mjx/experiments/", r"\b(?!\.py)")):
        text = _layout_entries(readme, entries)
        for p in sorted(folder.glob("*.py")):
            if p.name != "__init__.py" and not re.search(
                    r"(?<![\w.])" + re.escape(p.stem) + suffix, text):
                missing.append(p.relative_to(REPO_ROOT).as_posix())
    assert not missing, f"docs/layout.md does not name {missing}"


def _cells(text: str, heading: str) -> dict[str, list[float]]:
    """{row name: every number of its cells} from the tables under ``heading``."""
    section = text.split(heading, 1)[1].split("\n## ", 1)[0]
    rows = {}
    for line in section.splitlines():
        cells = [c.strip() for c in line.strip().strip("|").split("|")]
        if len(cells) == 5 and cells[0] not in ("controller", "---"):
            rows[cells[0]] = [float(x) for c in cells[1:] for x in c.split("±")]
    return rows


def test_task_md_quotes_the_paper_numbers_of_the_report():
    quoted = _cells((REPO_ROOT / "docs" / "task.md").read_text(), "## The paper's numbers")
    home = {**published.PAPER_T1, **published.PAPER_T2}
    flat = {published.paper_name(key): [float(x) for v in vals for x in (v if isinstance(v, tuple) else (v,))]
            for key, vals in home.items()}
    assert quoted == flat

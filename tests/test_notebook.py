"""The exploration notebook executes headless on the CPU, so it cannot rot."""

from __future__ import annotations

import os

import nbformat
import pytest
from nbclient import NotebookClient

from ballbeam_mjx.config import REPO_ROOT


@pytest.mark.heavy
def test_explore_rollouts_notebook_runs(monkeypatch):
    path = REPO_ROOT / "experiments" / "notebooks" / "explore_rollouts.ipynb"
    nb = nbformat.read(path, as_version=4)
    monkeypatch.setenv("NOTEBOOK_DURATION", "2.0")
    monkeypatch.setenv("PYTHONPATH", str(REPO_ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    monkeypatch.setenv("MPLBACKEND", "Agg")
    NotebookClient(nb, timeout=600, kernel_name="python3",
                   resources={"metadata": {"path": str(REPO_ROOT)}}).execute()
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])]
    assert not [o for o in outputs if o.get("output_type") == "error"]
    text = "".join(o.get("text", "") for o in outputs if o.get("output_type") == "stream")
    assert "PID, v_max 0.1" in text

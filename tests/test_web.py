"""The browser page (web/, docs/web.md): its model is env.mj_model, and ``make web-test``
passes: the JS port of the hierarchy matches the JAX functions on every call recorded from
a C-engine rollout (1e-5), and headless Chromium, running the page for 10 s from the fixed
start, ends where MuJoCo's C engine ends with the same controller (sim2sim's drift
tolerance), for RL and PID."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import mujoco
import numpy as np
import pytest

from ballbeam_mjx.experiments import web

REPO_ROOT = Path(__file__).resolve().parent.parent
WEB_TEST_TIMEOUT_S = 900  # a fresh machine: apt's Chromium, npm ci, the references, the browser


def test_the_model_patch_rebuilds_the_env_model(env):
    """The plain compile of the XML with model.json's fields written in is env.mj_model,
    field for field (what the page does in MuJoCo WebAssembly)."""
    patch = web.model_patch(env)
    assert patch["fields"], "model.py writes fields the XML does not hold"
    m = mujoco.MjModel.from_xml_path(str(REPO_ROOT / patch["xml"]))
    for name, values in patch["fields"].items():
        getattr(m, name).reshape(-1)[:] = values
    for name, value in patch["opt"].items():
        setattr(m.opt, name, value)
    for name, value in web._arrays(env.mj_model).items():
        np.testing.assert_array_equal(getattr(m, name), value, err_msg=name)


def _missing_tools() -> str | None:
    """Why make web-test cannot run here, or None."""
    for tool in ("node", "npm", "make"):
        if shutil.which(tool) is None:
            return f"no {tool} on PATH"
    chromium = os.environ.get("CHROMIUM", "/usr/bin/chromium")
    if not os.access(chromium, os.X_OK) and not (os.geteuid() == 0 and shutil.which("apt-get")):
        return f"no Chromium at {chromium}, and not root with apt-get to install it"
    return None


@pytest.mark.heavy
def test_make_web_test_matches_the_c_engine():
    why = _missing_tools()
    if why is not None:
        if os.environ.get("CI") == "true":
            pytest.fail(f"make web-test cannot run on CI: {why}")
        pytest.skip(why)
    # The suite runs inside the installed venv (make test installs first): not again here.
    proc = subprocess.run(["make", "-o", "install", "web-test", f"PY={sys.executable}"],
                          cwd=REPO_ROOT, capture_output=True, text=True,
                          timeout=WEB_TEST_TIMEOUT_S)
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    assert "port: web/control.js matches the JAX hierarchy" in proc.stdout
    report = json.loads((REPO_ROOT / "web" / "gen" / "web_test.json").read_text())
    runs = {r["controller"]: r for r in report["runs"]}
    assert set(runs) == {"rl", "pid"}
    assert report["tol_m"] == web.FINAL_E_TOL_M
    for r in runs.values():
        assert abs(r["final_e_browser_m"] - r["final_e_c_engine_m"]) <= web.FINAL_E_TOL_M
        assert r["terminated"] == r["c_terminated"]
    # The RL policy balances the ball from the fixed start, and again after a push: SR's
    # criterion in the browser; the page's controls move the goal, push, switch.
    assert runs["rl"]["success"] and abs(runs["rl"]["final_e_browser_m"]) < 0.01
    assert report["rl_after_push"]["success"]
    assert report["interaction"]["ok"] and report["interaction"]["pushed"] > 0
    fetched = report["fetched"]
    assert any(name.endswith("mujoco.wasm") and s["bytes"] > 0 for name, s in fetched.items())

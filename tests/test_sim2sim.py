"""The engine cross-check (docs/tools.md): the C-engine rollout (mujoco.mj_step, hierarchy on
the host) reproduces the MJX rollout, terminations included, and the command writes both
engines' metrics.

Tolerances. MJX runs in float32 and the C engine in float64, so the error traces start
equal and then part by rounding: one float32 ulp of a position on the 1 m beam is ULP =
1.2e-7 m. Over the first 0.1 s (6 decisions) the mirror must hold to 4 ULP: a wrong step
order, a fresh instead of a stale xmat or a missing substep shows up at once well above
that. Over 1 s rounding grows through the closed loop (PID's e'' gain Kp Td / dt is
hundreds of m/s per m), so e(t) must agree to TOL_1S = 0.5 mm: 1/20 of the SR tolerance
(10 mm) and 1/40 of the settle zone (20 mm), so no metric can move by more than a threshold
crossing, and 100x less than the ball travels in these episodes (asserted).
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from ballbeam_mjx import results
from ballbeam_mjx.cli import main
from ballbeam_mjx.config import EnvConfig, EvalConfig
from ballbeam_mjx.constants import PID_CAPS
from ballbeam_mjx.control import pid
from ballbeam_mjx.evaluate import initial_states
from ballbeam_mjx.experiments import sim2sim

EV = EvalConfig(episodes=2, duration_s=1.0)
N_STEPS = 60
ULP = float(np.spacing(np.float32(1.0)))
TOL_1S = 5e-4  # m
# A PID far too aggressive and uncapped: it throws the beam past theta_max within 1 s in
# one of the two episodes (asserted), so the freeze at termination is checked too.
WILD = pid.PIDGains.make(2000.0, 1.0, 0.5)
PROTOTYPE = pid.PIDGains.make(8.0, 1.0, 1.0)  # the prototype's grid point


@pytest.fixture(scope="module")
def group():
    """The prototype PID (moderate gains, so the tolerance argument above holds; the
    searched cap-0.3 gains amplify rounding 100x more) at the committed caps plus the wild
    run, one batch (one MJX compile)."""
    gains = {c: PROTOTYPE for c in PID_CAPS}
    gains[np.inf] = WILD
    return sim2sim.entry_group(EnvConfig(), "pid", gains, PID_CAPS + (np.inf,))


@pytest.fixture(scope="module")
def both(group):
    init = initial_states(group.env, EV.seed, EV.episodes)
    c, e_c = sim2sim.c_rollout(group, init, N_STEPS, EV)
    m, e_m = sim2sim.mjx_rollout(group, EV)
    return c, e_c, m, e_m


def test_c_engine_matches_mjx_trajectories(both):
    c, e_c, m, e_m = both
    n = len(PID_CAPS)
    assert e_c.shape == e_m.shape == (n + 1, EV.episodes, N_STEPS + 1)
    np.testing.assert_array_equal(e_c[..., 0], e_m[..., 0])  # the same initial states
    assert np.abs(e_c[:n, :, -1] - e_c[:n, :, 0]).min() > 100 * TOL_1S  # the ball travels
    np.testing.assert_allclose(e_c[..., :7], e_m[..., :7], rtol=0, atol=4 * ULP)
    np.testing.assert_allclose(e_c, e_m, rtol=0, atol=TOL_1S)
    for key in ("SR", "FR"):
        np.testing.assert_array_equal(c[key], m[key])
    for key in ("CONT_s", "CLIT_s"):  # at most one 60 Hz sample apart
        np.testing.assert_allclose(c[key], m[key], rtol=0, atol=1.01 / 60)


def test_termination_freezes_in_both_engines(both):
    c, e_c, m, e_m = both
    assert c["FR"][-1].sum() == m["FR"][-1].sum() >= 1
    for trace, fr in ((e_c[-1], c["FR"][-1]), (e_m[-1], m["FR"][-1])):
        for ep in np.flatnonzero(fr):
            moving = np.flatnonzero(np.diff(trace[ep]) != 0)
            assert moving[-1] + 2 < N_STEPS  # frozen well before the end ...
            assert np.all(trace[ep, moving[-1] + 1:] == trace[ep, -1])  # ... and for good
    ends = [np.flatnonzero(np.diff(t[ep]) != 0)[-1] for t in (e_c[-1], e_m[-1])
            for ep in np.flatnonzero(c["FR"][-1])]
    assert len(set(ends)) == 1  # at the same step


def test_command_writes_both_engines(tmp_path, group, monkeypatch):
    """The CLI end to end on the tiny protocol. The real build_groups runs (policy and gains
    files load, three groups); the rollouts then use the PID group above, so the test reuses
    its compiled MJX program instead of compiling three more (~30 s each on 2 cores)."""
    real = sim2sim.build_groups

    def pid_only(*args, **kw):
        assert [g.controller.name for g in real(*args, **kw)] == ["rl", "pid", "lqr"]
        return [group]

    monkeypatch.setattr(sim2sim, "build_groups", pid_only)
    monkeypatch.setenv("BALLBEAM_COMMAND", "test sim2sim")
    assert main(["sim2sim", "--episodes", str(EV.episodes), "--set",
                 f"eval.duration_s={EV.duration_s}", "--out-dir", str(tmp_path)]) == 0
    doc = json.loads((tmp_path / "sim2sim.json").read_text())
    assert doc["eval"]["episodes"] == EV.episodes and doc["eval"]["duration_s"] == EV.duration_s
    assert doc["provenance"]["command"] == "test sim2sim" and doc["provenance"]["wall_s"] > 0
    assert [r["name"] for r in doc["rows"]] == [r.name for r in group.rows]
    for r in doc["rows"]:
        for engine in ("mjx", "c"):
            assert set(r[engine]) == set(results.METRIC_KEYS)
        for k in results.METRIC_KEYS:
            assert r["diff_c_minus_mjx"][k] == pytest.approx(r["c"][k]["mean"] - r["mjx"][k]["mean"])
        assert r["met"]["all"] == (r["met"]["SR"] and r["met"]["CONT_s"])
    assert doc["all_met"] == all(r["met"]["all"] for r in doc["rows"])
    assert isinstance(doc["notes"], str) and doc["notes"]


def _per_ep(sr, cont):
    """Per-episode metrics [1, E] from SR outcomes and CONT values."""
    sr, cont = np.asarray(sr, np.float32)[None], np.asarray(cont, np.float32)[None]
    return {"SR": sr, "FR": np.zeros_like(sr), "SE_mm": 5.0 * (1 - sr) + 1.0,
            "CONT_s": cont, "CLIT_s": cont}


def test_a_missed_target_is_explained_by_the_measurements():
    """A row whose outcomes change with the engine: the target is missed, and the note
    blames sensitivity only when shifted starts change as many outcomes in C alone."""
    row = sim2sim.Row("PID, v_max 0.5", "pid", "pid", 0.5, [0], (0,))
    mjx, c = _per_ep([1, 1, 1, 1], [2.0] * 4), _per_ep([1, 0, 1, 0], [2.0, 10.0, 2.0, 10.0])
    e = np.zeros((1, 4, N_STEPS + 1), np.float32)
    e_c = e.copy()
    e_c[0, 1, 30:] = 0.01
    r = sim2sim.compare_row(row, mjx, c, e, e_c, 60.0)
    assert not r["met"]["SR"] and not r["met"]["CONT_s"] and not r["met"]["all"]
    assert r["episode_changes"]["SR_changed"] == 2
    assert r["trace_drift"]["episodes_apart"] == 1
    assert r["trace_drift"]["first_apart_s_min"] == pytest.approx(30 / 60)
    r["c_sensitivity"] = sim2sim.sensitivity(row, c, mjx)  # shifted C == MJX: all explained
    assert "sensitivity to rounding" in sim2sim.explain([r])
    r["c_sensitivity"] = sim2sim.sensitivity(row, c, c)  # shifted C == C: nothing explained
    note = sim2sim.explain([r])
    assert "engines themselves differ" in note and row.name in note


def test_one_termination_law_serves_both_engines(both, monkeypatch):
    """env.terminated is the one termination test: replaced by one that ends every episode
    at once, both the MJX rollout and the C-engine rollout end every episode (with the real
    law the same prototype PID ends none of them: the fixture)."""
    from ballbeam_mjx import env as envlib
    assert not both[0]["FR"][:len(PID_CAPS)].any() and not both[2]["FR"][:len(PID_CAPS)].any()
    monkeypatch.setattr(envlib, "terminated", lambda task, length, p_b, theta: p_b == p_b)
    g = sim2sim.entry_group(EnvConfig(), "pid", {0.1: PROTOTYPE}, (0.1,))  # a fresh env: fresh traces
    ev = EvalConfig(episodes=2, duration_s=0.2)
    c, _ = sim2sim.c_rollout(g, initial_states(g.env, ev.seed, ev.episodes), 12, ev)
    m, _ = sim2sim.mjx_rollout(g, ev)
    assert c["FR"].all() and m["FR"].all()

"""The ablation pipeline end to end at smoke size (``make ablation-smoke``), the
hypothesis subsets, and the report's computed verdicts on hand-made tables."""

from __future__ import annotations

import json

import pytest

from ballbeam_mjx import training
from ballbeam_mjx.constants import RL_V_MAX
from ballbeam_mjx.experiments import ablation, report
from ballbeam_mjx.cli import main
from ballbeam_mjx.config import ConfigError


def test_ablation_smoke_pipeline(tmp_path):
    out = tmp_path / "abl"
    assert main(["ablation", "--preset", "smoke", "--episodes", "4", "--out-dir", str(out)]) == 0
    doc = json.loads((out / "table2.json").read_text())
    assert doc["table"] == "table2"
    assert [r["name"] for r in doc["rows"]] == [c.name for c in ablation.TABLE2]
    for r, c in zip(doc["rows"], ablation.TABLE2):
        assert r["obs"] == "pid" and r["v_max"] == c.v_max and r["curriculum"]
        assert 0.0 <= r["SR"]["mean"] <= 100.0 and len(r["SR"]["per_seed"]) == 1
    prov = doc["provenance"]
    for key in ("command", "git_commit", "device", "jax", "mujoco", "wall_s", "config", "seeds"):
        assert key in prov
    assert (out / "ablation_timeseries.png").stat().st_size > 10_000
    text = report.build(out)
    assert "Table II" in text and "**H1**" in text


def test_hypothesis_subsets():
    assert {c.v_max for c in ablation.conditions_for("H1")} == {0.1, 0.3, 0.5}
    assert len(ablation.conditions_for("H2")) == 4
    assert [c.v_max for c in ablation.conditions_for("H3")] == [RL_V_MAX]
    with pytest.raises(ConfigError):
        ablation.conditions_for("H4")
    # Same-obs conditions train together: one vmapped program for all of Table II.
    assert len(training.groups(ablation.TABLE2)) == 1


def _row(name, controller, obs, v_max, sr, se=5.0, cont=5.0, std=0.0):
    stat = lambda m: {"mean": m, "std": std, "per_seed": [m] * (5 if controller == "rl" else 1)}
    return {"name": name, "controller": controller, "obs": obs, "v_max": v_max, "SR": stat(sr),
            "SE_mm": stat(se), "CONT_s": stat(cont), "CLIT_s": stat(1.0), "FR": stat(0.0)}


def _tables(rl_pid_sr, rl_full_sr=100.0, rl_pid_cont=5.0):
    t1 = {"rows": [_row("PID, v_max 0.1", "pid", "pid", 0.1, 100.0, se=2.0, cont=2.6),
                   _row("PID, v_max 0.3", "pid", "pid", 0.3, 60.0),
                   _row("PID, v_max 0.5", "pid", "pid", 0.5, 15.0),
                   _row("RL (full obs), v_max 0.5", "rl", "full", 0.5, rl_full_sr, se=1.0, cont=1.5)]}
    caps = (0.1, 0.3, 0.5, None)
    t2 = {"rows": [_row(f"RL (pid obs), {c}", "rl", "pid", c, s, se=1.0, cont=rl_pid_cont)
                   for c, s in zip(caps, rl_pid_sr)]}
    return t1, t2


def test_report_verdicts_paper_shape():
    """The paper's outcome: RL on PID inputs no better than PID -> H1, H2 refuted, H3 supported."""
    s = report.hypotheses(*_tables((90.0, 36.0, 7.0, 2.0)))
    assert "refuted" in s[0] and "refuted" in s[1] and "is supported" in s[2]


def test_report_verdicts_opposite_shape():
    """If RL on PID inputs beat PID and matched full RL, the verdicts flip."""
    s = report.hypotheses(*_tables((100.0, 95.0, 99.0, 98.0), rl_pid_cont=1.5))
    assert "supported" in s[0] and "is supported" in s[1] and "not supported" in s[2]


def test_report_without_tables_says_so():
    s = report.hypotheses(None, None)
    assert all("cannot be judged yet" in x for x in s)

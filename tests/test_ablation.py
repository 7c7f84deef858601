"""The ablation pipeline end to end at smoke size (``make ablation-smoke``), the
hypothesis subsets, and the report's computed verdicts on hand-made tables."""

from __future__ import annotations

import json

import pytest

from ballbeam_mjx import training
from ballbeam_mjx.experiments import ablation, recheck, report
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
    # Every row names its policy file; re-evaluated from it, two rows (an MLP and a linear
    # actor) give their committed numbers (make eval's check).
    for r in doc["rows"]:
        assert r["actor"] in ("mlp", "linear") and (out / "policies" / r["policy"].split("/")[-1]).is_file()
    assert all(len(r["learned_pid"]["kp"]) == 1 for r in doc["rows"] if r["actor"] == "linear")
    for r in doc["rows"]:
        for k in ("SR", "CONT_s"):
            assert len(r[k]["ci95"]) == 2
    names = [doc["rows"][0]["name"], doc["rows"][-1]["name"]]
    checked = recheck.recheck(out, tables=("table2.json",), names=names, log=lambda *a: None)
    assert [c["name"] for c in checked] == names and all(c["ok"] for c in checked), checked
    text = report.build(out)
    assert "Table II" in text and "**H1**" in text


def test_hypothesis_subsets():
    assert {(c.v_max, c.actor) for c in ablation.conditions_for("H1")} == {
        (0.1, "linear"), (0.3, "linear"), (0.5, "linear")}
    h2 = ablation.conditions_for("H2")
    assert len(h2) == 8 and {c.actor for c in h2} == {"mlp", "linear"}
    assert {c.obs for c in ablation.conditions_for("H3")} == {"pid", "full"}
    assert {c.curriculum for c in ablation.conditions_for("H3")} == {None}  # trained alike
    with pytest.raises(ConfigError):
        ablation.conditions_for("H4")
    # MLP and linear actors on the same inputs train together: one program for Table II.
    assert len(training.groups(ablation.TABLE2)) == 1
    assert training.actors(ablation.TABLE2) == ("mlp", "linear")


def _row(name, controller, obs, v_max, sr, se=5.0, cont=5.0, spread=0.0, actor="mlp"):
    n = 5 if controller == "rl" else 1
    stat = lambda m: {"mean": m, "per_seed": [m + spread * (i - 2) for i in range(n)]
                      if n > 1 else [m]}
    return {"name": name, "controller": controller, "obs": obs, "v_max": v_max, "SR": stat(sr),
            "SE_mm": stat(se), "CONT_s": stat(cont), "CLIT_s": stat(1.0), "FR": stat(0.0),
            "actor": actor}


CAPS = (0.1, 0.3, 0.5, None)
PID_SR = (100.0, 60.0, 15.0)


def _tables(linear_sr, mlp_sr, subsets_sr=(80.0, 100.0), cont=5.0):
    """Table I (PID per cap), Table II (MLP and linear on PID's inputs per cap), Table III
    (the `pid` and `full` subsets, identically trained)."""
    t1 = {"rows": [_row(f"PID, v_max {c}", "pid", "pid", c, s, cont=2.6)
                   for c, s in zip(CAPS, PID_SR)]
          + [_row("RL (full obs), v_max 0.5", "rl", "full", 0.5, 100.0, cont=1.5)]}
    t2 = {"rows": [_row(f"RL (pid obs), {c}", "rl", "pid", c, s, cont=cont)
                   for c, s in zip(CAPS, mlp_sr)]
          + [_row(f"RL linear (pid obs), {c}", "rl", "pid", c, s, cont=cont, actor="linear")
             for c, s in zip(CAPS, linear_sr)]}
    t3 = {"rows": [_row(f"RL ({o} obs), v_max 0.5", "rl", o, 0.5, s, cont=1.5)
                   for o, s in zip(("pid", "full"), subsets_sr)]}
    return t1, t2, t3


def test_recheck_tolerance_scales_with_a_large_se():
    """A diverging row (SE hundreds of mm) may move by what a few episodes can move it;
    a row near the goal keeps the absolute allowance, and SR's stays fixed."""
    far = 300.0
    inside = far * recheck.FLIP_SHARE * 0.9
    assert recheck.within("SE_mm", far + inside, far)
    assert not recheck.within("SE_mm", far + 2 * inside, far)
    near = 1.0
    assert recheck.within("SE_mm", near + 0.9 * recheck.TOLERANCE["SE_mm"], near)
    assert not recheck.within("SE_mm", near + 2 * recheck.TOLERANCE["SE_mm"], near)
    assert not recheck.within("SR", 2 * recheck.TOLERANCE["SR"], 0.0)


def test_report_verdicts_paper_shape():
    """The paper's outcome: neither tuning nor the nonlinear map helps, information does."""
    s = report.hypotheses(*_tables(linear_sr=(100.0, 60.0, 15.0, 2.0),
                                   mlp_sr=(100.0, 60.0, 15.0, 2.0)))
    assert "is not supported" in s[0] and "is not supported" in s[1] and "is supported" in s[2]


def test_report_verdicts_opposite_shape():
    """Tuning helps at every cap, the MLP beats the linear at every cap, information not."""
    s = report.hypotheses(*_tables(linear_sr=(100.0, 90.0, 60.0, 20.0),
                                   mlp_sr=(100.0, 100.0, 95.0, 90.0), subsets_sr=(100.0, 100.0),
                                   cont=1.0))
    assert "**H1** (" in s[0] and ") is supported" in s[0]
    assert ") is mixed (holds at v_max 0.3, v_max 0.5, no cap; not at v_max 0.1)" in s[1]
    assert "is not supported (level)" in s[2]


def test_overlapping_intervals_are_level():
    """A big mean difference whose seed intervals overlap is no verdict either way."""
    t1, t2, t3 = _tables(linear_sr=(100.0, 60.0, 15.0, 2.0), mlp_sr=(100.0, 60.0, 15.0, 2.0))
    wide = _row("RL (pid obs), v_max 0.3", "rl", "pid", 0.3, 75.0, spread=20.0)
    narrow = _row("RL linear (pid obs), v_max 0.3", "rl", "pid", 0.3, 60.0, actor="linear")
    assert report.compare(wide, narrow)[0] == 0
    assert report.compare(dict(wide, SR=narrow["SR"] | {"per_seed": [75.0] * 5}), narrow)[0] == 1


def test_report_without_tables_says_so():
    s = report.hypotheses(None, None, None)
    assert all("cannot be judged yet" in x for x in s)

"""make eval's comparison: the allowance a rounding can use, and a row outside it measured
for its rounding sensitivity (its parameters moved by a few float32 roundings)."""

from __future__ import annotations

import json

import jax.numpy as jnp
import pytest

from ballbeam_mjx import results
from ballbeam_mjx.experiments import recheck

def test_recheck_allows_what_a_few_flipped_episodes_move():
    """The allowance is what FLIP_SHARE of the episodes can move a mean: 1 SR point per 1%
    of episodes, that share of the episode's duration on CONT; a diverging row (SE hundreds
    of mm) moves by that share of its value, a row near the goal keeps the floor."""
    dur, n = 10.0, 1000
    share = recheck.FLIP_SHARE
    assert recheck.within("SR", 75.0 - 0.9 * 100 * share, 75.0, dur)
    assert not recheck.within("SR", 75.0 - 1.1 * 100 * share, 75.0, dur)
    assert recheck.within("CONT_s", 5.0 + 0.9 * share * dur, 5.0, dur)
    assert not recheck.within("CONT_s", 5.0 + 1.1 * share * dur, 5.0, dur)
    assert recheck.within("CONT_s", 5.0 + 0.9 * share * 2 * dur, 5.0, 2 * dur)  # longer episodes
    far = 300.0
    assert recheck.within("SE_mm", far * (1 + 0.9 * share), far, dur)
    assert not recheck.within("SE_mm", far * (1 + 1.1 * share), far, dur)
    assert recheck.within("SE_mm", 1.0 + 0.9 * recheck.SE_FLOOR_MM, 1.0, dur)
    assert not recheck.within("SE_mm", 1.0 + 1.1 * recheck.SE_FLOOR_MM, 1.0, dur)
    # Six episodes of 1000 that end 10 s later or sooner: ~6 flips, within a 1% share.
    diff = {"SR": -0.1, "FR": 0.0, "SE_mm": 0.3, "CONT_s": 6 * dur / n, "CLIT_s": 0.0}
    assert recheck.flips(diff, n, dur) == pytest.approx(6.0)
    assert recheck.flips(diff, n, dur) <= share * n


def _stat(m):
    return {"mean": m, "std": 0.0, "ci95": [m, m], "per_seed": [m]}


def _fake_rebuild(slope_sr: float):
    """A controller whose SR moves by ``slope_sr`` points per 1e-6 of relative parameter
    move (a relay-like PID: rounding moves episodes) and whose other metrics stay."""
    base = {"SR": 75.0, "FR": 0.0, "SE_mm": 6.5, "CONT_s": 5.0, "CLIT_s": 1.0}

    def rebuild(row):
        def metrics(p, eval_cfg):
            move = (float(p) - 1.0) * 1e6
            return dict(base, SR=base["SR"] + slope_sr * move)
        return metrics, jnp.asarray(1.0, jnp.float32)
    return rebuild


@pytest.mark.parametrize("slope,committed_sr,ok", [
    (0.0, 75.5, True),  # within the allowance: no perturbation needed
    (0.0, 77.0, False),  # outside it, and rounding moves nothing: it differs
    (0.5, 76.8, True),  # outside it, but rounding alone spans 74-76 (20 flips): it matches
    (0.5, 90.0, False),  # outside even that span
    (3.0, 77.0, None),  # rounding alone spans 69-81 (120 flips, over MAX_SPAN_SHARE's 30):
    (3.0, 90.0, False),  # a chaotic row vouches for nothing (uncheckable), and outside its
])                       # span it still differs
def test_a_row_outside_the_allowance_is_measured_for_rounding(tmp_path, monkeypatch, slope,
                                                               committed_sr, ok):
    monkeypatch.setattr(recheck, "rebuild", _fake_rebuild(slope))
    row = {"name": "PID, v_max 0.3", "controller": "pid", "obs": "pid", "v_max": 0.3,
           "seeds": [0], "gains": {"kp": 590.0, "ti": 0.58, "td": 0.79},
           "SR": _stat(committed_sr), "FR": _stat(0.0), "SE_mm": _stat(6.5),
           "CONT_s": _stat(5.0), "CLIT_s": _stat(1.0)}
    doc = {"eval": {"episodes": 1000, "duration_s": 10.0, "seed": 12345}, "rows": [row]}
    (tmp_path / "table1.json").write_text(json.dumps(doc))
    lines = []
    [rec] = recheck.recheck(tmp_path, tables=("table1.json",), log=lines.append)
    assert rec["ok"] is ok, lines
    assert rec.get("chaotic", False) == (ok is None)
    assert ("UNCHECKABLE" in lines[-1]) == (ok is None) and ("DIFFERS" in lines[-1]) == (ok is False)
    measured = abs(committed_sr - 75.0) > recheck.allowance("SR", committed_sr, 10.0)
    assert ("perturbed" in rec) == measured  # only a row outside the allowance is measured
    if measured:
        moves = [1e6 * (float(jnp.float32(1.0 + e)) - 1.0) for e in recheck.PERTURBATIONS]
        assert rec["perturbed"]["SR"] == pytest.approx(
            [75.0 + slope * min(moves), 75.0 + slope * max(moves)], abs=1e-3)
        assert "under rounding-level parameter moves" in lines[0]
    assert set(rec["got"]) == set(results.METRIC_KEYS)


def test_scaled_moves_every_float_leaf_and_nothing_else():
    tree = {"w": jnp.ones(3, jnp.float32), "n": jnp.asarray(4, jnp.int32)}
    out = recheck.scaled(tree, 1.0 + 1e-6)
    assert out["n"] == 4 and out["w"].dtype == jnp.float32
    assert float(out["w"][0]) != 1.0


def test_make_evals_records_are_written_with_provenance_and_shown_in_the_report(tmp_path, monkeypatch):
    """Two rows re-evaluated (one inside the allowance, one outside: measured under rounding),
    their records written atomically beside the tables, and the report's table of them."""
    from ballbeam_mjx.experiments import report
    monkeypatch.setattr(recheck, "rebuild", _fake_rebuild(0.5))
    rows = [{"name": name, "controller": "pid", "obs": "pid", "v_max": 0.3, "seeds": [0],
             "gains": {"kp": 1.0, "ti": 1.0, "td": 1.0}, "SR": _stat(sr), "FR": _stat(0.0),
             "SE_mm": _stat(6.5), "CONT_s": _stat(5.0), "CLIT_s": _stat(1.0)}
            for name, sr in (("PID, v_max 0.3", 75.0), ("PID (other), v_max 0.3", 76.8))]
    doc = {"eval": {"episodes": 1000, "duration_s": 10.0, "seed": 12345}, "rows": rows}
    (tmp_path / "table1.json").write_text(json.dumps(doc))
    assert "`make eval` re-evaluates" in "\n".join(report._sensitivity_part(tmp_path))  # none yet
    found = recheck.recheck(tmp_path, tables=("table1.json",), log=lambda *a: None)
    path = recheck.write_records(found, tmp_path, 1.5)
    saved = json.loads(path.read_text())
    assert saved["records"] == json.loads(json.dumps(found))
    assert saved["max_span_share"] == recheck.MAX_SPAN_SHARE and saved["provenance"]["wall_s"] == 1.5
    assert not list(tmp_path.glob("*.tmp"))
    text = "\n".join(report._sensitivity_part(tmp_path))
    lines = {ln.split(" | ")[1]: ln for ln in text.splitlines() if ln.startswith("| table1.json")}
    assert "not measured (within the allowance)" in lines["PID, v_max 0.3"]
    lo, hi = found[1]["perturbed"]["SR"]
    assert f"{lo:.1f}-{hi:.1f} / 5.000-5.000 | {found[1]['span_flips']:.1f} | matches" in lines["PID (other), v_max 0.3"]


def _span_row(sr_mean: float) -> dict:
    return {k: _stat(v) for k, v in
            {"SR": sr_mean, "FR": 0.0, "SE_mm": 6.5, "CONT_s": 5.0, "CLIT_s": 1.0}.items()}


@pytest.mark.parametrize("sr_span,committed,outcome", [
    ((74.0, 76.0), 75.5, recheck.VOUCHED),   # 20 flips wide, the value inside
    ((74.0, 76.0), 80.0, recheck.OUTSIDE),   # the value outside a narrow span
    ((70.0, 80.0), 75.5, recheck.CHAOTIC),   # 100 flips wide: inside, but it proves nothing
    ((70.0, 80.0), 95.0, recheck.OUTSIDE),   # outside even a wide span: it differs
])
def test_judge_tells_vouched_chaotic_and_outside_apart(sr_span, committed, outcome):
    span = {"SR": list(sr_span), "FR": [0.0, 0.0], "SE_mm": [6.5, 6.5], "CONT_s": [5.0, 5.0],
            "CLIT_s": [1.0, 1.0]}
    assert recheck.judge(_span_row(committed), span, 1000, 10.0) == outcome


def test_the_report_shows_each_records_verdict():
    """REPORT.md's rounding table names a chaotic row uncheckable, apart from a match, a
    difference and a copy (report.sensitivity_md on hand-made records)."""
    from ballbeam_mjx.experiments import report
    got = {"SR": 75.0, "CONT_s": 5.0}
    span = {"SR": [70.0, 80.0], "CONT_s": [4.9, 5.1]}
    records = [{"table": "table1.json", "name": "a", "got": got, "flips": 0.0, "ok": True},
               {"table": "table1.json", "name": "b", "got": got, "flips": 3.0, "ok": None,
                "chaotic": True, "perturbed": span, "span_flips": 100.0},
               {"table": "table1.json", "name": "c", "got": got, "flips": 30.0, "ok": False,
                "perturbed": span, "span_flips": 100.0},
               {"table": "table3.json", "name": "d", "ok": True}]
    lines = report.sensitivity_md({"max_span_share": 0.03, "records": records}).splitlines()
    verdicts = {ln.split(" | ")[1]: ln.split(" | ")[-1] for ln in lines[2:6]}
    assert verdicts == {"a": "matches |", "b": "uncheckable (chaotic: wider than the bound) |",
                        "c": "differs |", "d": "matches its source |"}

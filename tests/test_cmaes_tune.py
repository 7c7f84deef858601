"""CMA-ES over the PID's log gains (design/cmaes_tune.py, make tune-pid-cmaes): it spends at
least the gain search's candidate-episodes per start and cap, scores each generation of
every start and cap as one batch, and climbs the objective; at smoke size the command writes
the gains file (per cap, per start: gains, objective, evaluations, convergence), the rows
and the figure."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ballbeam_mjx.design import cmaes_tune, pid_search
from ballbeam_mjx.experiments.presets import PID_CMAES, PID_SEARCH

OPTIMUM = np.log([40.0, 1.0, 0.5])  # a smooth stand-in objective's peak (log Kp, Ti, Td)


def test_presets_spend_at_least_the_searchs_budget():
    for name, cfg in PID_CMAES.items():
        assert cfg.search == PID_SEARCH[name] and cfg.episodes == cfg.search.episodes_stage2
        spent = cmaes_tune.generations(cfg) * cfg.popsize * cfg.episodes
        assert spent >= pid_search.episodes_per_cap(cfg.search)
    assert cmaes_tune.generations(PID_CMAES["smoke"]) == 2


def test_cmaes_climbs_a_smooth_objective_one_batch_per_generation(monkeypatch):
    batches = []

    def fake_score(env, cfg, eval_cfg, points, cap_of, batch):
        batches.append((len(points), batch, sorted(set(np.round(cap_of, 3)))))
        return -np.sum((np.log(points) - OPTIMUM) ** 2, axis=1)

    monkeypatch.setattr(cmaes_tune, "_score", fake_score)
    cfg = cmaes_tune.CMAConfig(search=PID_SEARCH["smoke"], popsize=6, generations=25, caps=(0.1, 0.5))
    starts = {"a": {0.1: (2.0, 0.25, 0.25), 0.5: (2.0, 0.25, 0.25)},
              "b": {0.1: pid_search.box_centre(), 0.5: pid_search.box_centre()}}
    found = cmaes_tune.tune(None, cfg, None, starts, log=lambda *a: None)
    assert batches == [(2 * 2 * 6, 2 * 2 * 6, [0.1, 0.5])] * 25  # every start and cap at once
    for cap in ("0.1", "0.5"):
        for name, r in found[cap].items():
            first = -np.sum((np.log(list(r["start"].values())) - OPTIMUM) ** 2)
            assert r["objective"] > max(first, -0.05)  # from several log units away to near 0
            curve = np.asarray(r["convergence"])
            assert np.all(np.diff(curve[:, 1]) >= 0) and curve[-1, 1] == r["objective"]
            assert r["candidate_episodes"] == curve[-1, 0] == 25 * 6 * cfg.episodes
    start, best = cmaes_tune.best_of_starts(found)["0.1"]
    assert best["objective"] == max(r["objective"] for r in found["0.1"].values())


@pytest.mark.heavy
def test_tune_pid_cmaes_smoke_writes_gains_convergence_and_figure(tmp_path):
    """The job at smoke size without the evaluation-set rows (pid_rows, which make
    tune-pid's smoke test covers): one compiled shape for the hand grid and every generation."""
    import dataclasses
    from ballbeam_mjx.config import EnvConfig, EvalConfig
    from ballbeam_mjx.experiments import tune_pid
    out = tmp_path / "pid_cmaes_gains.json"
    tune_pid.run_cmaes(PID_CMAES["smoke"], "smoke", EnvConfig(),
                       dataclasses.replace(EvalConfig(), episodes=4, duration_s=0.5),
                       out_path=out, hand_path=tmp_path / "absent.json", rows=False,
                       log=lambda *a: None)
    doc = json.loads(out.read_text())
    assert set(doc["results"]) == {"0.1"} and "rows" not in doc
    assert set(doc["results"]["0.1"]) == {cmaes_tune.HAND, cmaes_tune.CENTRE, cmaes_tune.SEARCHED}
    assert doc["starts"][cmaes_tune.HAND].startswith("the hand grid")  # no hand gains file
    hand = doc["results"]["0.1"][cmaes_tune.HAND]["start"]
    assert tuple(hand.values()) in pid_search.hand_grid()
    for r in doc["results"]["0.1"].values():
        assert r["candidate_episodes"] >= doc["search_budget_per_cap"]
        assert len(r["convergence"]) == doc["generations"] == 2
    assert doc["best"]["0.1"]["from"] in doc["results"]["0.1"]
    assert doc["provenance"]["seeds"] and "git_commit" in doc["provenance"]
    assert (tmp_path / "pid_cmaes_convergence.png").stat().st_size > 10_000


def _pid_row(cap, sr, lo, hi, tag=""):
    from ballbeam_mjx import results
    st = lambda m: {"mean": m, "std": 0.0, "per_seed": [m], "ci95": [m, m]}
    key = results.RowKey.of("pid", "pid", cap, tag=tag)
    return {"name": key.label, "controller": "pid", "obs": "pid", "v_max": cap, "tag": tag,
            "seeds": [0], "gains": {"kp": 10.0 + sr, "ti": 1.0, "td": 0.5},
            "SR": dict(st(sr), ci95=[lo, hi]), "FR": st(0.0), "SE_mm": st(5.0),
            "CONT_s": st(9.0), "CLIT_s": st(1.0)}


def test_table1_takes_cmaes_gains_only_where_they_win_beyond_the_intervals(tmp_path):
    from ballbeam_mjx.config import EvalConfig
    from ballbeam_mjx.experiments import report, tune_pid
    table, gains = tmp_path / "table1.json", tmp_path / "pid_gains.json"
    table.write_text(json.dumps({"rows": [_pid_row(0.3, 75.0, 72.0, 78.0),
                                          _pid_row(0.5, 44.0, 41.0, 47.0)]}))
    gains.write_text(json.dumps({"gains": {c: {"kp": 1.0, "ti": 1.0, "td": 1.0} for c in ("0.3", "0.5")}}))
    cma = [_pid_row(0.3, 78.0, 75.0, 81.0, "CMA-ES"), _pid_row(0.5, 60.0, 57.0, 63.0, "CMA-ES")]
    best = {"0.3": {"objective": 77.0}, "0.5": {"objective": 58.0}}
    got = tune_pid.adopt_better(cma, best, table, gains, EvalConfig(), 0.5, {"command": "t"},
                                log=lambda *a: None)
    assert got == [0.5]  # 78 vs 75 overlaps: Table I keeps its row at 0.3
    rows = {r["v_max"]: r for r in json.loads(table.read_text())["rows"]}
    assert rows[0.3]["SR"]["mean"] == 75.0 and "tuner" not in rows[0.3]
    assert rows[0.5]["SR"]["mean"] == 60.0 and rows[0.5]["tuner"] == "CMA-ES"
    assert rows[0.5]["name"] == "PID, v_max 0.5" and rows[0.5]["tag"] == ""
    g = json.loads(gains.read_text())["gains"]
    assert g["0.5"]["kp"] == 70.0 and g["0.5"]["tuner"] == "CMA-ES" and g["0.3"]["kp"] == 1.0
    text = "\n".join(report._paper_part(json.loads(table.read_text()), None, None))
    assert "PID, v_max 0.5: gains found by CMA-ES" in text and "PID, v_max 0.3: gains" not in text
    assert tune_pid.adopt_better(cma[:1], best, table, gains, EvalConfig(), 0.5, {}) == []


def test_out_dir_gets_copies_of_what_the_tuner_reads_and_may_change(tmp_path):
    from ballbeam_mjx import results
    from ballbeam_mjx.experiments import tune_pid
    assert tune_pid.cmaes_paths(None) == {}
    kw = tune_pid.cmaes_paths(tmp_path / "out")
    assert kw["out_path"] == tmp_path / "out" / "pid_cmaes_gains.json" and not kw["out_path"].exists()
    assert kw["gains_path"].read_bytes() == pid_search.GAINS_PATH.read_bytes()
    assert kw["table_path"].read_bytes() == (results.RESULTS_DIR / "table1.json").read_bytes()

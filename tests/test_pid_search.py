"""The PID gain search: its box is widened while a winner sits at a bound, the winners
record their distance to each bound, and `make tune-pid` writes gains, convergence and rows."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ballbeam_mjx.cli import main
from ballbeam_mjx.design import pid_search
from ballbeam_mjx.experiments.presets import PID_SEARCH


def test_bound_distance_is_the_fraction_of_the_log_range():
    cfg = pid_search.SearchConfig(kp_range=(1.0, 100.0), ti_range=(0.1, 10.0), td_range=(0.01, 1.0))
    d = pid_search.bound_distance({"kp": 10.0, "ti": 0.1, "td": 1.0}, cfg)
    np.testing.assert_allclose(d["kp"], [0.5, 0.5])
    np.testing.assert_allclose(d["ti"], [0.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(d["td"], [1.0, 0.0], atol=1e-12)


def test_a_winner_at_a_bound_widens_the_box_and_searches_again(monkeypatch):
    """Kp wants 2000 (above the box): the upper Kp bound grows until the winner is inside."""
    boxes = []

    def fake_once(env, cfg, eval_cfg, caps, log):
        boxes.append(cfg.box)
        kp = min(2000.0, cfg.kp_range[1])
        g = {"kp": kp, "ti": 1.0, "td": 0.1, "train_score": 1.0}
        return {"0.1": dict(g, bound_distance=pid_search.bound_distance(g, cfg))}, {}

    monkeypatch.setattr(pid_search, "search_once", fake_once)
    cfg = pid_search.SearchConfig()
    found, _, final = pid_search.search(None, cfg, None, (0.1,), log=lambda *a: None)
    assert [b["kp"][1] for b in boxes] == [1024.0, 4096.0]
    assert final.kp_range == (cfg.kp_range[0], 4096.0) and final.ti_range == cfg.ti_range
    assert min(min(v) for v in found["0.1"]["bound_distance"].values()) >= pid_search.BOUND_MARGIN


@pytest.mark.heavy
def test_tune_pid_smoke_writes_gains_bounds_convergence_and_rows(tmp_path):
    out = tmp_path / "pid"
    assert main(["tune-pid", "--preset", "smoke", "--episodes", "4", "--set",
                 "eval.duration_s=0.5", "--out-dir", str(out)]) == 0
    doc = json.loads((out / "pid_gains.json").read_text())
    assert set(doc["gains"]) == {"0.1", "0.3", "0.5"}
    smoke = PID_SEARCH["smoke"]
    for cap, g in doc["gains"].items():
        assert set(g["bound_distance"]) == {"kp", "ti", "td"}
        curve = doc["convergence"][cap]
        assert len(curve["stage1"]) == smoke.candidates
        assert len(curve["stage2_and_refinement"]) == (
            smoke.finalists + smoke.refine_rounds * smoke.refine_candidates)
        assert curve["stage2_and_refinement"][-1] == g["train_score"]  # the winner is the best
        assert np.all(np.diff(curve["stage1"]) >= 0)
    assert (out / "pid_search_convergence.png").stat().st_size > 10_000
    rows = json.loads((out / "table1.json").read_text())["rows"]
    assert [r["name"] for r in rows] == ["PID, v_max 0.1", "PID, v_max 0.3", "PID, v_max 0.5"]


def test_successive_halving_keeps_the_best_of_each_rung(monkeypatch):
    """Rungs score the best of the rung before on more episodes; the last rung's episodes
    are stage 2's (the refinement's). With a score that is a known function of the gains,
    the survivors of every rung are that rung's best, and the pool is the last rung's."""
    from ballbeam_mjx.design import pid_search as ps
    calls = []

    def fake_score(env, gains, caps, seed, episodes, eval_cfg, chunk, cfg):
        calls.append((len(caps), seed, episodes))
        return -np.abs(np.log(np.asarray(gains.kp)) - np.log(40.0)) - 0.01 * np.asarray(caps)

    monkeypatch.setattr(ps, "_score_many", fake_score)
    cfg = ps.SearchConfig(candidates=64, episodes_stage2=100, refine_rounds=0,
                          rungs=((64, 4), (16, 16), (4, 100)))
    first, pool = ps._stages(None, cfg, None, (0.1, 0.3), lambda *a: None)
    assert calls == [(128, ps.PID_SEARCH_SEEDS[0], 4), (32, ps.PID_SEARCH_SEEDS[0], 16),
                     (8, ps.PID_SEARCH_SEEDS[1], 100)]
    kp = np.asarray(ps.candidates(cfg).kp)
    best4 = sorted(np.abs(np.log(kp) - np.log(40.0)))[:4]
    for cap in (0.1, 0.3):
        got = sorted(abs(np.log(p[1]) - np.log(40.0)) for p in pool[cap])
        np.testing.assert_allclose(got, best4, rtol=1e-6)
    assert first.shape == (2, 64)
    assert ps.episodes_per_cap(cfg) == 64 * 4 + 16 * 16 + 4 * 100
    with pytest.raises(ValueError, match="rungs"):
        ps.stage_plan(ps.SearchConfig(candidates=64, episodes_stage2=100, rungs=((32, 4), (4, 100))))


def test_the_gpu_search_costs_a_quarter_of_the_grid():
    from ballbeam_mjx.design.pid_search import episodes_per_cap
    from ballbeam_mjx.experiments import presets
    grid, halving = presets.PID_SEARCH["gpu-grid"], presets.PID_SEARCH["gpu"]
    assert episodes_per_cap(halving) <= 0.25 * episodes_per_cap(grid)
    assert (halving.candidates, halving.kp_range, halving.ti_range, halving.td_range) == (
        grid.candidates, grid.kp_range, grid.ti_range, grid.td_range)  # the same box and draws

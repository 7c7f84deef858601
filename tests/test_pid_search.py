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


def test_the_halving_search_costs_a_quarter_of_the_grid():
    from ballbeam_mjx.design.pid_search import episodes_per_cap
    from ballbeam_mjx.experiments import presets
    grid, halving = presets.PID_SEARCH["gpu"], presets.PID_SEARCH["gpu-halving"]
    assert episodes_per_cap(halving) <= 0.25 * episodes_per_cap(grid)
    assert (halving.candidates, halving.kp_range, halving.ti_range, halving.td_range) == (
        grid.candidates, grid.kp_range, grid.ti_range, grid.td_range)  # the same box and draws


def _fake_search_once(boxes, wants):
    """search_once's stand-in: the winner is ``wants`` clipped into the box it is given."""
    def once(env, cfg, eval_cfg, caps, log):
        boxes.append(cfg.box)
        g = {k: float(np.clip(wants[k], *cfg.box[k])) for k in cfg.box}
        g["train_score"] = 1.0
        return {"0.1": dict(g, bound_distance=pid_search.bound_distance(g, cfg))}, {}
    return once


def test_a_winner_at_a_lower_bound_widens_the_box_down(monkeypatch):
    """Td wants 1 ms (below the box's 5 ms): the lower Td bound falls by WIDEN a round
    until the winner is inside; the other bounds stay."""
    boxes = []
    monkeypatch.setattr(pid_search, "search_once",
                        _fake_search_once(boxes, {"kp": 10.0, "ti": 1.0, "td": 0.001}))
    cfg = pid_search.SearchConfig()
    _, _, final = pid_search.search(None, cfg, None, (0.1,), log=lambda *a: None)
    lows = [b["td"][0] for b in boxes]
    assert lows == pytest.approx([0.005, 0.005 / pid_search.WIDEN, 0.005 / pid_search.WIDEN ** 2])
    assert final.td_range == (pytest.approx(lows[-1]), cfg.td_range[1])
    assert final.kp_range == cfg.kp_range and final.ti_range == cfg.ti_range


def test_fixed_lower_bounds_never_widen(monkeypatch):
    """A gain in ``fixed_lower`` (its lower bound means "off"): a winner at it is kept there,
    one search, the box unchanged; its upper bound still widens."""
    boxes = []
    monkeypatch.setattr(pid_search, "search_once",
                        _fake_search_once(boxes, {"kp": 10.0, "ti": 1.0, "td": 0.001}))
    cfg = pid_search.SearchConfig(fixed_lower=("td",))
    found, _, final = pid_search.search(None, cfg, None, (0.1,), log=lambda *a: None)
    assert len(boxes) == 1 and final.box == cfg.box
    assert found["0.1"]["td"] == cfg.td_range[0]
    boxes.clear()
    monkeypatch.setattr(pid_search, "search_once",
                        _fake_search_once(boxes, {"kp": 10.0, "ti": 1.0, "td": 10.0}))
    _, _, final = pid_search.search(None, cfg, None, (0.1,), log=lambda *a: None)
    assert len(boxes) == 2 and final.td_range == (cfg.td_range[0], cfg.td_range[1] * pid_search.WIDEN)


def test_max_widen_running_out_keeps_the_last_box(monkeypatch):
    """Kp wants more than any box allowed: after max_widen widenings the search stops and
    returns its last winner, still at the bound (its bound_distance says so)."""
    boxes = []
    monkeypatch.setattr(pid_search, "search_once",
                        _fake_search_once(boxes, {"kp": 1e9, "ti": 1.0, "td": 0.1}))
    cfg = pid_search.SearchConfig(max_widen=2)
    found, _, final = pid_search.search(None, cfg, None, (0.1,), log=lambda *a: None)
    assert [b["kp"][1] for b in boxes] == [1024.0, 4096.0, 16384.0]
    assert final.kp_range == (cfg.kp_range[0], 16384.0)
    assert found["0.1"]["kp"] == 16384.0 and found["0.1"]["bound_distance"]["kp"][1] == pytest.approx(0.0)
    boxes.clear()
    pid_search.search(None, pid_search.SearchConfig(max_widen=0), None, (0.1,), log=lambda *a: None)
    assert len(boxes) == 1  # 0: never widened


def test_the_hand_preset_scores_exactly_the_27_point_grid():
    """RL-PID's hand-tuned start: the 'hand' preset's candidates are the grid's 27 points
    (Kp x Ti x Td, 3 values each, the prototype's best 8, 1 s, 1 s among them), one rung, no
    refinement, no widening."""
    cfg = PID_SEARCH["hand"]
    g = pid_search.candidates(cfg)
    got = sorted(zip(*(np.asarray(getattr(g, k)).tolist() for k in ("kp", "ti", "td"))))
    assert got == sorted(pid_search.hand_grid()) and len(set(got)) == 27
    assert (8.0, 1.0, 1.0) in got
    assert pid_search.stage_plan(cfg) == ((27, 1000),) and cfg.refine_rounds == 0 and cfg.max_widen == 0

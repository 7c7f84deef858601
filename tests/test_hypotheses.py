"""The hypotheses as pure functions: hand-made tables in, a Verdict out (the rows compared,
their intervals, the outcome and the sentence), and the one comparison rule every verdict
reads (results.compare). No file is read and no module state is kept."""

from __future__ import annotations

import pytest

from ballbeam_mjx import results
from ballbeam_mjx.experiments import findings, hypotheses
from ballbeam_mjx.experiments.hypotheses import MIXED, NO_VERDICT, NOT_SUPPORTED, NOT_YET, SUPPORTED

K = results.RowKey.of


def stat(values):
    return results.stat(values, key="SR")


def row(controller, obs, cap, sr, cont, actor=None, tag=None, seeds=5, spread=0.0, fr=0.0, **extra):
    """A row with ``seeds`` per-seed values (SR around ``sr`` by +-spread)."""
    srs = [sr + spread * ((i % 2) * 2 - 1) for i in range(seeds)] if seeds > 1 else [sr]
    r = {"controller": controller, "obs": obs, "v_max": cap, "SR": stat(srs),
         "CONT_s": stat([cont] * seeds), "FR": stat([fr] * seeds), **extra}
    if actor:
        r["actor"] = actor
    if tag is not None:
        r["tag"] = tag
    return r


def test_compare_reads_sr_then_cont_with_margins_and_intervals():
    a, b = row("rl", "pid", 0.3, 90.0, 2.0, "mlp"), row("pid", "pid", 0.3, 70.0, 2.0, seeds=1)
    c = results.compare(a, b)
    assert (c.sign, c.decided_by, c.a, c.b) == (1, "SR", K("rl", "pid", 0.3, "mlp"), K("pid", "pid", 0.3))
    assert c.means["SR"] == pytest.approx((90.0, 70.0))
    assert results.compare(b, a).sign == -1
    # SR within the margin: CONT decides, if it differs by more than 10% of the larger.
    fast = row("rl", "pid", 0.3, 72.0, 1.0, "mlp")
    assert results.compare(fast, b)[:4] == (K("rl", "pid", 0.3, "mlp"), K("pid", "pid", 0.3), 1, "CONT_s")
    same = row("rl", "pid", 0.3, 72.0, 1.95, "mlp")
    assert results.compare(same, b).sign == 0 and results.compare(same, b).decided_by == ""
    # A big mean difference whose seed intervals overlap is level.
    wide = row("rl", "pid", 0.3, 80.0, 2.0, "mlp", spread=25.0)
    assert results.compare(wide, b).sign == 0


def test_interval_of_a_one_run_row_is_widened_to_its_further_sets():
    r = row("pid", "pid", 0.3, 75.0, 5.0, seeds=1)
    r["SR"]["ci95"], r["SR"]["eval_seed_spread"] = [72.0, 78.0], [70.0, 79.0]
    assert results.interval(r, "SR") == (70.0, 79.0)
    del r["SR"]["ci95"]
    assert results.interval(r, "SR") == (70.0, 79.0)  # the point 75 widened to the spread


def _t1(pid_sr=(100.0, 60.0, 15.0)):
    rows = [row("pid", "pid", c, s, 2.6, seeds=1, gains={"kp": 10.0, "ti": 1.0, "td": 0.5})
            for c, s in zip((0.1, 0.3, 0.5), pid_sr)]
    rows.append(row("rl", "full", 0.5, 100.0, 1.2, "mlp"))
    rows.append(row("rl", "full", 0.5, 1.0, 9.9, "mlp", seeds=1, trainer="brax ppo.train", tag="stock"))
    return {"rows": rows}


def _t2(rlpid_sr, mlp_sr=(100.0, 99.0, 93.0), linear_sr=(100.0, 18.0, 1.0)):
    rows = [row("rl", "pid", c, s, 1.5, "mlp") for c, s in zip((0.1, 0.3, 0.5), mlp_sr)]
    rows += [row("rl", "pid", c, s, 2.5, "linear", tag="zero-initialised")
             for c, s in zip((0.1, 0.3, 0.5), linear_sr)]
    rows += [row("rl", "pid", c, s, 2.0, "pid", tag="from the searched gains")
             for c, s in zip((0.1, 0.3, 0.5), rlpid_sr)]
    return {"rows": rows}


def test_h1_is_a_value_naming_the_rows_it_compared():
    v = hypotheses.h1(_t1(), _t2(rlpid_sr=(100.0, 90.0, 60.0)))
    assert v.hypothesis == "H1" and v.outcome == SUPPORTED
    assert [c for c, _ in v.compared] == [0.1, 0.3, 0.5]
    assert [cmp.b for _, cmp in v.compared] == [K("pid", "pid", c) for c in (0.1, 0.3, 0.5)]
    assert {cmp.a.actor for _, cmp in v.compared} == {"pid"}
    # At 0.1 both are at 100%: the CONT of RL-PID (2.0) vs PID (2.6) decides.
    assert v.compared[0][1].decided_by == "CONT_s"
    assert v.sentence.startswith("**H1** (RL finds better control parameters than PID tuning) is supported.")
    worse = hypotheses.h1(_t1(), _t2(rlpid_sr=(100.0, 30.0, 5.0)))
    assert worse.outcome == MIXED and "holds at v_max 0.1; not at v_max 0.3, v_max 0.5" in worse.sentence
    none = hypotheses.h1(_t1(), _t2(rlpid_sr=(90.0, 30.0, 5.0)))
    assert none.outcome == NOT_SUPPORTED


def test_h1_without_rl_pid_rows_cannot_be_judged():
    v = hypotheses.h1(_t1(), {"rows": [r for r in _t2((1, 1, 1))["rows"] if r["actor"] != "pid"]})
    assert v.outcome == NOT_YET and v.compared == () and "cannot be judged yet" in v.sentence


def test_h2_picks_the_best_linear_controller_per_cap():
    v = hypotheses.h2(_t1(), _t2(rlpid_sr=(100.0, 60.0, 20.0)))
    best = {c: cmp.b for c, cmp in v.compared}
    # 0.1: every linear one at 100%, the fastest (CONT 2.0: RL-PID) is the best; 0.3 and 0.5: the
    # searched PID's 60% / 15% against RL-PID's 60% / 20% and the linear actor's 18% / 1%.
    assert best[0.1] == K("rl", "pid", 0.1, "pid", "from the searched gains")
    assert v.outcome == SUPPORTED and all(cmp.a.actor == "mlp" for _, cmp in v.compared)


def test_failed_rows_are_in_no_verdict():
    t2 = _t2(rlpid_sr=(100.0, 90.0, 60.0))
    for r in t2["rows"]:
        if r["actor"] == "pid":
            r["FR"] = stat([100.0] * 5)
    v = hypotheses.h1(_t1(), t2)
    assert v.outcome == NO_VERDICT and len(v.skipped) == 3 and v.compared == ()


def test_h3_compares_table3s_pid_and_full_subsets_trained_alike():
    t3 = {"rows": [row("rl", "pid", 0.5, 80.0, 2.4, "mlp", tag=""), row("rl", "full", 0.5, 100.0, 1.3, "mlp", tag=""),
                   row("lqr", "full", 0.5, 100.0, 1.24, seeds=1)]}
    v = hypotheses.h3(_t1(), _t2((100.0, 90.0, 60.0)), t3)
    assert v.outcome == SUPPORTED
    assert v.compared[0][1].a == K("rl", "full", 0.5, "mlp") and v.compared[0][1].b == K("rl", "pid", 0.5, "mlp")
    assert v.compared[1][0] == "paper's setting"  # Table I's full row vs Table II's pid row


def test_table3_findings_pick_table1s_rl_row_by_key_whatever_the_order():
    """The stock Brax PPO row shares controller rl and obs full with Table I's RPO row; with
    it first, the LQR finding must still compare against RPO's row."""
    t3 = {"rows": [row("lqr", "full", 0.5, 100.0, 1.24, seeds=1),
                   row("rl", "pid", 0.5, 80.0, 2.4, "mlp", tag=""), row("rl", "full", 0.5, 100.0, 1.3, "mlp", tag="")]}
    t1 = _t1()
    t1["rows"].reverse()  # the Brax PPO row first
    text = findings.linear_full_state(t1, t3)
    assert "Brax PPO" not in text and "level with RL (full obs), v_max 0.5" in text
    # A failed full-observation row is never the reference: Table III's own row is used.
    for r in t1["rows"]:
        if r.get("trainer") is None and r["controller"] == "rl":
            r["FR"] = stat([100.0] * 5)
    assert "CONT 1.24 vs 1.30" in findings.linear_full_state(t1, t3)


def test_the_filter_finding_concludes_only_what_the_numbers_carry():
    lag = lambda gains, filt, noise, sr: {"gains": gains, "filter": filt, "noise": noise,
                                          "v_max": 0.1, "SR": sr, "FR": 0.0}
    doc = {"returns": [], "filter_lag": [
        lag(g, f, n, sr) for g in ("searched PID", "filtered design") for f, n, sr in
        ((False, 0.0, 100.0), (True, 0.0, 40.0), (False, 1.0, 0.0), (True, 1.0, 40.0))]}
    assert "so its lag, not the gains, is what costs the PID there" in findings.filter_cost(doc)[0]
    for r in doc["filter_lag"]:
        if r["filter"] and r["noise"] == 0.0:
            r["SR"] = 98.0  # the filter costs 2 points: within the margin, no conclusion
    assert "costs the PID" not in findings.filter_cost(doc)[0]


def test_rpo_vs_stock_brax_ppo_is_judged_by_key_and_names_both_budgets():
    t1 = _t1()
    for r in t1["rows"]:
        r["env_steps_per_seed"] = 20_971_520
    stock = next(r for r in t1["rows"] if r.get("trainer"))
    stock.update(SR=stat([100.0] * 5), CONT_s=stat([2.1] * 5), seeds=[0, 1, 2, 3, 4])
    next(r for r in t1["rows"] if r["controller"] == "rl" and not r.get("trainer"))["seeds"] = [0, 1, 2, 3, 4]
    [text] = findings.trainers(t1)
    assert text.startswith("**RPO vs stock Brax PPO**: RL (full obs), v_max 0.5 is better than Brax PPO (stock)")
    assert text.count("21.0M env steps x 5 seed(s)") == 2
    stock["FR"] = stat([100.0] * 5)  # a failed training: no sentence
    assert findings.trainers(t1) == []


def test_an_rl_pid_row_from_other_than_todays_searched_gains_is_left_out_of_h1():
    t1 = _t1()
    t2 = _t2(rlpid_sr=(100.0, 90.0, 60.0))
    for r in t2["rows"]:
        if r["actor"] == "pid":
            r["pid_start"] = {"kp": 10.0, "ti": 1.0, "td": 0.5}  # Table I's gains: current
            r["saturated_share"] = [0.25] * 5
    v = hypotheses.h1(t1, t2)
    assert v.outcome == SUPPORTED and "Left out" not in v.sentence
    assert "Share of evaluation steps at |a| >= 0.9999 a_max:" in v.sentence and "25%" in v.sentence
    t2["rows"][-1]["pid_start"] = {"kp": 590.0, "ti": 0.58, "td": 0.79}  # searched since
    v = hypotheses.h1(t1, t2)
    assert "Left out, a start that is not Table I's current gains" in v.sentence
    assert [c for c, _ in v.compared] == [0.1, 0.3]
    assert dict(v.skipped) == {0.5: "no RL-PID row"}


# ---- Table V, the noise diagnosis and the engine cross-check on hand-made rows --------------
def _cell(controller, obs, cond, sr, cont, noise, delay=0, seeds=1, fr=0.0, **extra):
    return dict(row(controller, obs, 0.5 if controller != "pid" else 0.1, sr, cont, seeds=seeds,
                    fr=fr, **extra), condition=cond, noise=noise, delay=delay)


def _t5():
    conds = (("noise x0", 0.0, 0), ("noise x1", 1.0, 0), ("noise x1 + latency 1 step", 1.0, 1))
    rows = []
    for cond, noise, delay in conds:
        rows.append(_cell("pid", "pid", cond, 100.0 if noise == 0 else 10.0, 2.0, noise, delay))
        rows.append(_cell("lqg", "full", cond, 100.0 if noise == 0 else 97.0, 1.5, noise, delay))
        for obs, sr in (("full", 99.0), ("pid", 60.0)):
            rows.append(_cell("rl", obs, cond, sr if noise else 100.0, 1.8, noise, delay, seeds=5,
                              actor="mlp", tag="noise-trained", noise_trained=True, memory=0))
    return {"rows": rows}


def test_table5_names_the_best_per_condition_the_goal_and_h3_under_noise():
    out = findings.table5(_t5())
    assert out[0] == "**noise x0**: best LQG (full obs), v_max 0.5 (SR 100.0%, CONT 1.50 s)."  # CONT breaks the tie
    assert out[1].startswith("**noise x1**: best RL (full obs, noise-trained), v_max 0.5 (SR 99.0%")
    goal = next(s for s in out if s.startswith("**Goal at noise x1**"))
    assert "met by LQG (full obs), v_max 0.5, RL (full obs, noise-trained), v_max 0.5." in goal
    h3 = next(s for s in out if s.startswith("**Rich observations under noise (H3)**"))
    assert "noise x1: better (SR 99.0" in h3 and "noise x0: level" in h3


def test_table5_keeps_a_failed_training_out_of_every_finding():
    t5 = _t5()
    for r in t5["rows"]:
        if r["controller"] == "rl" and r["obs"] == "pid":
            r["FR"] = stat([100.0] * 5)
    out = findings.table5(t5)
    assert out[0].startswith("**RL (pid obs, noise-trained), v_max 0.5**: its training failed")
    assert all("RL (pid obs" not in s for s in out[1:-1])
    assert "no verdict (RL (pid obs, noise-trained), v_max 0.5: training failed)" in out[-1]


def test_did_dropping_the_ball_pay_reads_the_returns():
    ret = lambda c, noise, without, with_cap, fr: {"controller": c, "noise": noise, "FR": fr,
                                                    "return_without_cap": without,
                                                    "return_with_cap": with_cap}
    doc = {"returns": [ret("RL (pid obs, noise-trained)", 1.0, -41.4, -41.1, 99.9),
                       ret("PID filtered, v_max 0.1", 1.0, -14.9, -14.9, 0.0)]}
    [s] = findings.dropping_paid(doc)
    assert s.startswith("**Did dropping the ball pay (noise x1)?** No:") and "training that failed" in s
    doc["returns"][0]["return_without_cap"] = -5.0
    [s] = findings.dropping_paid(doc)
    assert s.startswith("**Did dropping the ball pay (noise x1)?** Yes:") and "exploit explains" in s
    doc["returns"][0]["FR"] = 2.5  # a policy that keeps the ball: the question does not arise
    [s] = findings.dropping_paid(doc)
    assert "does not arise" in s and "Yes" not in s and "collapse" not in s


def test_sim2sim_findings_say_within_or_outside_the_targets():
    r = lambda name, dsr, dcont, met: {"name": name, "controller": "pid", "obs": "pid", "v_max": 0.3,
                                       "diff_c_minus_mjx": {"SR": {"mean": dsr}, "CONT_s": {"mean": dcont}},
                                       "met": {"all": met}}
    doc = {"targets": {"SR_points": 2.0, "CONT_s": 0.05},
           "rows": [r("a", 0.0, 0.0, True), r("b", 3.5, -0.097, False)]}
    a, b = findings.sim2sim(doc)
    assert a.endswith("SR +0.0 points, CONT +0.000 s (within the targets 2 points / 0.05 s).")
    assert b.endswith("SR +3.5 points, CONT -0.097 s (outside the targets 2 points / 0.05 s).")

"""The gap decomposition as a pure function: hand-made tables in, per cap a ladder of six
steps (measured, missing with the make target that makes it, or training failed) and the
H1-H3 verdicts read off its steps, for every outcome; and the rule that picks Table I's
PID gains among the tuners."""

from __future__ import annotations

from ballbeam_mjx import results
from ballbeam_mjx.experiments import decomposition as dec

CAPS = (0.1, 0.3, 0.5)


def stat(values):
    return results.stat(values, key="SR")


def row(controller, obs, cap, sr, cont, actor=None, tag="", seeds=5, fr=0.0, **extra):
    r = {"controller": controller, "obs": obs, "v_max": cap, "SR": stat([sr] * seeds),
         "CONT_s": stat([cont] * seeds), "FR": stat([fr] * seeds), "tag": tag,
         "seeds": list(range(seeds)), **extra}
    if actor:
        r["actor"] = actor
    return r


def tables(hand=(100.0, 60.0, 14.0), rl_pid=(100.0, 70.0, 40.0), searched=(100.0, 75.0, 44.0),
           cma=(100.0, 75.0, 44.0), mlp=(100.0, 99.0, 93.0), full=(100.0, 100.0, 100.0),
           rl_pid_fr=0.0):
    """(Table I, Table II, CMA-ES file) with one value of SR per cap and step (None: absent)."""
    pid = lambda tag, srs: [row("pid", "pid", c, s, 2.0, tag=tag, seeds=1)
                            for c, s in zip(CAPS, srs) if s is not None]
    t1 = {"rows": pid("", searched)}
    t2 = {"rows": [row("rl", "pid", c, s, 1.5, "mlp") for c, s in zip(CAPS, mlp) if s is not None]
          + [row("rl", "pid", c, 1.0, 9.9, "linear", tag="zero-initialised") for c in CAPS]
          + [row("rl", "pid", c, s, 2.0, "pid", tag="from the hand-tuned gains", fr=rl_pid_fr,
                 env_steps_per_seed=20_971_520) for c, s in zip(CAPS, rl_pid) if s is not None]
          + [row("rl", "full", c, s, 1.2, "mlp") for c, s in zip(CAPS, full) if s is not None]}
    doc = {"episodes": 1000, "search_budget_per_cap": 145_152,
           "starts": {"hand-tuned": "", "box centre": "", "searched": ""},
           "results": {"0.1": {"hand-tuned": {"candidate_episodes": 152_000}}},
           "rows": pid("hand-tuned", hand) + pid("CMA-ES", cma)}
    return t1, t2, doc


def outcomes(t1, t2, cma) -> dict:
    """{(hypothesis, comparison index): (overall, per-cap outcomes)}."""
    out, seen = {}, {}
    for h, _, outcome, judged in dec.verdicts(dec.decompose(t1, t2, cma, CAPS)):
        i = seen[h] = seen.get(h, -1) + 1
        out[(h, i)] = (outcome, [j.outcome for j in judged])
    return out


def test_every_step_is_a_measured_row_with_its_interval():
    ladders = dec.decompose(*tables(), CAPS)
    assert list(ladders) == list(CAPS)
    for cap, steps in ladders.items():
        assert [s.key for s in steps] == [k for k, _, _ in dec.STEPS]
        assert all(s.status == dec.MEASURED and s.row["v_max"] == cap for s in steps)
        assert all(len(results.interval(s.row, "SR")) == 2 for s in steps)
    # The linear step is the best of the PID rows and the linear actor (SR 1%): the PID.
    assert ladders[0.5][3].row["controller"] == "pid"


def test_verdicts_supported_not_and_inconclusive():
    # RL-PID 68 / 40 vs hand 60 / 14 (supported), vs the best PID 75 / 44 (7 points below:
    # not supported; 4 points: level, inconclusive), MLP 99 / 93 vs linear 75 / 44 (supported;
    # at 0.1 both at 100%, the MLP settles in 1.5 s, the PID 2.0 s: supported by CONT).
    got = outcomes(*tables(rl_pid=(100.0, 68.0, 40.0)))
    assert got[("H1", 0)] == ("mixed", ["inconclusive", "supported", "supported"])
    assert got[("H1", 1)][1] == ["inconclusive", "not supported", "inconclusive"]
    assert got[("H2", 0)] == ("supported", ["supported"] * 3)
    assert got[("H3", 0)] == ("supported", ["supported"] * 3)
    got = outcomes(*tables(rl_pid=(100.0, 20.0, 5.0), mlp=(90.0, 50.0, 30.0)))
    assert got[("H1", 0)][1] == ["inconclusive", "not supported", "not supported"]
    assert got[("H2", 0)] == ("not supported", ["not supported"] * 3)


def test_missing_steps_name_their_make_target_and_carry_no_verdict():
    t1, t2, cma = tables(full=(None, None, None), rl_pid=(None, None, None))
    ladders = dec.decompose(t1, t2, None, CAPS)  # no CMA-ES file: no hand-tuned row
    assert [s.status for s in ladders[0.3]] == [dec.MISSING, dec.MISSING, dec.MEASURED,
                                                dec.MEASURED, dec.MEASURED, dec.MISSING]
    lines = dec.missing(ladders)
    assert any("hand-tuned PID" in x and "make tune-pid-cmaes-gpu" in x for x in lines)
    assert any("same program" in x and dec.TARGET["full"] in x for x in lines)
    got = outcomes(t1, t2, None)
    assert got[("H1", 0)] == (dec.NOT_YET, [dec.NOT_YET] * 3)
    assert got[("H3", 0)] == (dec.NOT_YET, [dec.NOT_YET] * 3)
    assert got[("H2", 0)][0] == dec.SUPPORTED  # judged on what is there
    text = dec.sentences(ladders)[0]
    assert "cannot be judged yet" in text and "make ablation-gpu H=H1" in text


def test_a_failed_training_is_shown_never_judged():
    t1, t2, cma = tables(rl_pid_fr=90.0)
    ladders = dec.decompose(t1, t2, cma, CAPS)
    assert ladders[0.1][1].status == dec.FAILED
    assert outcomes(t1, t2, cma)[("H1", 0)] == (dec.NO_VERDICT, [dec.NO_VERDICT] * 3)
    assert "failed" in dec.sentences(ladders)[0]
    # The failed RL-PID row is not the best linear controller either.
    assert all(s.row["controller"] == "pid" for s in (ladders[c][3] for c in CAPS))


def test_sentences_name_the_tuners_budgets_and_seeds():
    text = " ".join(dec.sentences(dec.decompose(*tables(), CAPS)))
    for part in ("27-point hand grid on 1000 training episodes", "RPO, 21.0M env steps per seed, 5 seed(s)",
                 "gain search (Table I, 145,152 candidate-episodes per cap)"):
        assert part in text


def test_table1_takes_another_tuners_gains_only_beyond_the_intervals():
    committed = row("pid", "pid", 0.5, 44.0, 9.0, seeds=1)
    committed["SR"]["ci95"] = [41.0, 47.0]
    close, far = (row("pid", "pid", 0.5, s, 9.0, tag="CMA-ES", seeds=1) for s in (48.0, 60.0))
    close["SR"]["ci95"], far["SR"]["ci95"] = [45.0, 51.0], [57.0, 63.0]
    assert dec.best_pid(committed, {"CMA-ES": close}) == (dec.SEARCH, committed)
    assert dec.best_pid(committed, {"CMA-ES": far}) == ("CMA-ES", far)
    assert dec.best_pid(committed, {"CMA-ES": None}) == (dec.SEARCH, committed)
    assert dec.best_pid(None, {"CMA-ES": close}) == ("CMA-ES", close)
    assert dec.best_pid(None, {}) == (None, None)
    # The ladder's best-PID step follows the rule: CMA-ES's 60 beats the searched 44.
    t1, t2, cma = tables(cma=(100.0, 75.0, 60.0))
    step = dec.decompose(t1, t2, cma, CAPS)[0.5][2]
    assert step.row["tag"] == "CMA-ES" and step.how.startswith("CMA-ES over the log gains")


def test_the_report_renders_each_step_and_the_figure_marks_the_missing(tmp_path):
    from ballbeam_mjx.experiments import plots, report
    t1, t2, cma = tables(rl_pid_fr=90.0, full=(None, None, None))
    ladders = dec.decompose(t1, t2, cma, CAPS)
    text = report.ladder_md(ladders[0.5])
    assert "| 2. RL-tuned PID (best of its starts) | RL-PID (pid obs, from the hand-tuned gains), v_max 0.5 (training failed) |" in text
    assert "| 1. hand-tuned PID | PID (hand-tuned), v_max 0.5 | the 27-point hand grid on 1000 training episodes | 14.0 [14.0, 14.0] |" in text
    assert f"| 6. MLP on the full observation, same program | missing: `{dec.TARGET['full']}`" in text
    plots.ladders(ladders, tmp_path / "ladder.png")
    assert (tmp_path / "ladder.png").stat().st_size > 10_000


def test_the_readme_form_holds_every_cap_in_one_table():
    """report.ladders_md (the README's short form): a column per cap, a line per step, each
    cell the step's SR and CONT with their intervals, "missing" where no row is, and a
    failed training marked."""
    from ballbeam_mjx.experiments import hypotheses, report
    t1, t2, cma = tables(rl_pid_fr=90.0, full=(None, None, None))
    ladders = dec.decompose(t1, t2, cma, CAPS)
    lines = report.ladders_md(ladders).splitlines()
    assert lines[0] == "| step | " + " | ".join(
        f"{hypotheses.cap_label(c)}: SR % / CONT s" for c in CAPS) + " |"
    steps = lines[2:]
    assert len(steps) == len(ladders[CAPS[0]])
    assert all(ln.count(" | ") == len(CAPS) for ln in steps)
    assert steps[5] == "| 6. MLP on the full observation, same program | " + " | ".join(
        ["missing"] * len(CAPS)) + " |"
    assert steps[0].split(" | ")[-1] == "14.0 [14.0, 14.0] / " + report._interval_text(
        ladders[0.5][0].row, "CONT_s", 2) + " |"
    assert "(training failed)" in steps[1].split(" | ")[-1]


def test_a_step_whose_seeds_split_is_named_with_those_seeds():
    """A trained step with one seed far below the rest (4 at 100%, one at 0% keeping the
    ball) is named with that seed's SR and FR; even seeds, or all low, are not a split."""
    t1, t2, cma = tables()
    full = next(r for r in t2["rows"] if r["obs"] == "full" and r["v_max"] == 0.3)
    full["SR"] = stat([0.0, 100.0, 100.0, 100.0, 100.0])
    [s] = dec.split_seeds(dec.decompose(t1, t2, cma, CAPS))
    assert s.startswith("**RL (full obs), v_max 0.3**") and "seed 0 SR 0.0% (FR 0.0%)" in s
    assert "other 4" in s
    full["SR"] = stat([0.0] * 5)  # every seed low: no split (a failed or weak row)
    full["SR"]["per_seed"][1] = 60.0  # ... nor a middle seed below the bar
    assert dec.split_seeds(dec.decompose(t1, t2, cma, CAPS)) == []
    assert dec.split_seeds(dec.decompose(*tables(), CAPS)) == []

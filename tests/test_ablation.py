"""The ablation pipeline end to end at smoke size (``make ablation-smoke``), the
hypothesis subsets, and the report's computed verdicts on hand-made tables."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ballbeam_mjx import results, training
from ballbeam_mjx.design import pid_search
from ballbeam_mjx.experiments import ablation, hypotheses, recheck, report
from ballbeam_mjx.experiments import train as train_job
from ballbeam_mjx.cli import main
from ballbeam_mjx.config import ConfigError


@pytest.mark.heavy
def test_ablation_smoke_pipeline(tmp_path, capsys):
    out = tmp_path / "abl"
    assert main(["ablation", "--preset", "smoke", "--episodes", "4", "--out-dir", str(out)]) == 0
    printed = capsys.readouterr().out  # ends with the gap decomposition at PID's caps
    assert "== The gap decomposition at v_max 0.1, v_max 0.3 and v_max 0.5" in printed
    assert "| 2. RL-tuned PID (best of its starts) | RL-PID (pid obs" in printed
    assert "**H1** (RL-tuned PID vs the best PID any tuner finds" in printed
    doc = json.loads((out / "table2.json").read_text())
    assert doc["table"] == "table2"
    conds = ablation.table2()
    assert [r["name"] for r in doc["rows"]] == [c.name for c in conds]
    for r, c in zip(doc["rows"], conds):
        assert r["obs"] == c.obs and r["v_max"] == c.v_max and r["curriculum"]
        assert 0.0 <= r["SR"]["mean"] <= 100.0 and len(r["SR"]["per_seed"]) == 1
    prov = doc["provenance"]
    for key in ("command", "git_commit", "device", "jax", "mujoco", "wall_s", "config", "seeds"):
        assert key in prov
    assert (out / "ablation_timeseries.png").stat().st_size > 10_000
    # Every row names its policy file; re-evaluated from it, two rows (an MLP and a linear
    # actor) give their committed numbers (make eval's check).
    for r in doc["rows"]:
        assert r["actor"] in ("mlp", "linear", "pid") and (out / "policies" / r["policy"].split("/")[-1]).is_file()
        # each row records the config it was trained with (the program's: curriculum, actors)
        train = r["provenance"]["config"]["train"]
        assert train["curriculum"] and train["actors"] == ["mlp", "linear", "pid"]
    assert all(len(r["learned_pid"]["kp"]) == 1 for r in doc["rows"] if r["actor"] != "mlp")
    assert all("bias" in r["learned_pid"] for r in doc["rows"] if r["actor"] == "linear")
    assert len({r["policy"] for r in doc["rows"]}) == len(doc["rows"])  # one file per row
    # An RL-PID row started at the searched gains records that start.
    searched = pid_search.load_gains()
    for r in doc["rows"]:
        if r["actor"] == "pid" and r["name"].find(ablation.SEARCHED_TAG) >= 0:
            assert r["pid_start"]["kp"] == pytest.approx(float(searched[r["v_max"]].kp))
    # Every linear and RL-PID row records its share of saturated evaluation steps; every
    # RL-PID row its law, its start and its end gains, which the training moved.
    for r in doc["rows"]:
        if r["actor"] in ("linear", "pid"):
            assert len(r["saturated_share"]) == 1 and 0.0 <= r["saturated_share"][0] <= 1.0
        if r["actor"] == "pid":
            assert r["pid_law"] == train_job.PID_LAW
            moved = [abs(np.log(r["learned_pid"][k][0] / r["pid_start"][k])) for k in ("kp", "ti", "td")]
            assert max(moved) > 1e-6, (r["name"], moved)
    for r in doc["rows"]:
        for k in ("SR", "CONT_s"):
            assert len(r[k]["ci95"]) == 2
    names = [doc["rows"][0]["name"], doc["rows"][-1]["name"]]
    checked = recheck.recheck(out, tables=("table2.json",), names=names, log=lambda *a: None)
    assert [c["name"] for c in checked] == names and all(c["ok"] for c in checked), checked
    text = report.build(out)
    assert "Table II" in text and "**H1**" in text


def test_saturated_share_counts_steps_at_the_limit():
    """|a| >= 0.9999 a_max counts, either sign; the trace's step 0 (the start's zero) does
    not; per run over its episodes and steps."""
    a_max = 0.05
    a = np.zeros((2, 1, 5))
    a[0, 0, 1:] = [a_max, -0.99995 * a_max, 0.999 * a_max, 0.0]
    a[1, 0, :] = [a_max, 0.0, 0.0, 0.0, -a_max]
    np.testing.assert_allclose(train_job.saturated_share(a, a_max), [0.5, 0.25])


def test_rl_pid_starts_from_hand_tuned_gains_beside_the_searched():
    """Given hand-tuned gains per cap (the 'hand' preset's winners), Table II holds an RL-PID
    run from them at each of PID's caps, tagged apart from the searched start."""
    from ballbeam_mjx.control import pid
    hand = {cap: pid.PIDGains.make(8.0, 1.0, 1.0) for cap in (0.1, 0.3, 0.5)}
    conds = ablation.table2(hand=hand)
    from_hand = [c for c in conds if c.tag == ablation.HAND_TAG]
    assert [c.v_max for c in from_hand] == [0.1, 0.3, 0.5]
    assert all(c.actor == "pid" and c.pid_start == pytest.approx((8.0, 1.0, 1.0)) for c in from_hand)
    assert len({c.name for c in conds}) == len(conds)  # one row key each
    assert ablation.from_hand({}) == ()


def test_hypothesis_subsets():
    h1 = ablation.conditions_for("H1")
    hand = pid_search.HAND_GAINS_PATH.is_file()  # the hand-tuned start once tune-pid-hand ran
    starts = (ablation.CENTRE_TAG, ablation.SEARCHED_TAG) + ((ablation.HAND_TAG,) if hand else ())
    assert {(c.v_max, c.actor, c.tag) for c in h1} == {
        (cap, "pid", tag) for cap in (0.1, 0.3, 0.5) for tag in starts}
    centre = pid_search.box_centre()
    committed = {ablation.SEARCHED_TAG: pid_search.load_gains()}
    if hand:
        committed[ablation.HAND_TAG] = pid_search.load_gains(pid_search.HAND_GAINS_PATH)
    for c in h1:
        want = centre if c.tag == ablation.CENTRE_TAG else tuple(
            float(getattr(committed[c.tag][c.v_max], k)) for k in ("kp", "ti", "td"))
        assert c.pid_start == pytest.approx(want)
    h2 = ablation.conditions_for("H2")
    assert len(h2) == 8 and {c.actor for c in h2} == {"mlp", "linear"}
    assert {c.obs for c in ablation.conditions_for("H3")} == {"pid", "full"}
    assert {c.curriculum for c in ablation.conditions_for("H3")} == {None}  # trained alike
    with pytest.raises(ConfigError):
        ablation.conditions_for("H4")
    # Every Table II actor on the same inputs trains together: one program.
    conds = ablation.table2()
    assert len(training.groups(conds)) == 1
    assert training.actors(conds) == ("mlp", "linear", "pid")
    # The box centre is the geometric centre of the PID search's box.
    box = pid_search.SearchConfig().box
    assert centre == pytest.approx([(lo * hi) ** 0.5 for lo, hi in box.values()])


def test_a_pid_actor_needs_its_start_and_only_it_takes_one():
    bad = [training.Variant("pid", 0.1, actor="pid"),
           training.Variant("pid", 0.1, actor="pid", pid_start=(1.0, -1.0, 1.0)),
           training.Variant("pid", 0.1, actor="linear", pid_start=(1.0, 1.0, 1.0))]
    for v in bad:
        with pytest.raises(ConfigError, match="pid_start"):
            training.actors([v])


def _row(name, controller, obs, v_max, sr, se=5.0, cont=5.0, spread=0.0, actor="mlp", fr=0.0,
         **extra):
    n = 5 if controller == "rl" else 1
    stat = lambda m: {"mean": m, "per_seed": [m + spread * (i - 2) for i in range(n)]
                      if n > 1 else [m]}
    row = {"name": name, "controller": controller, "obs": obs, "v_max": v_max, "SR": stat(sr),
           "SE_mm": stat(se), "CONT_s": stat(cont), "CLIT_s": stat(1.0), "FR": stat(fr),
           "tag": "", **extra}
    return dict(row, actor=actor) if controller == "rl" else row


CAPS = (0.1, 0.3, 0.5, None)
PID_SR = (100.0, 60.0, 15.0)
PID_GAINS = ({"kp": 40.0, "ti": 1.4, "td": 0.46}, {"kp": 590.0, "ti": 0.58, "td": 0.79},
             {"kp": 45.0, "ti": 0.79, "td": 0.85})
CENTRE = {"kp": 22.6, "ti": 3.16, "td": 0.141}


def _pid_row(name, cap, sr, cont, start, learned):
    """An RL-PID row: learned gains per seed (the same each), its start (its tag from its name)."""
    tag = name.split("obs, ", 1)[1].split(")", 1)[0]
    return _row(name, "rl", "pid", cap, sr, cont=cont, actor="pid", pid_start=start, tag=tag,
                learned_pid={k: [v] * 5 for k, v in learned.items()})


def _tables(rlpid_sr, mlp_sr, subsets_sr=(80.0, 100.0), cont=5.0, linear_sr=(50.0, 5.0, 1.0, 1.0),
            reached=False):
    """Table I (PID per cap), Table II (per cap the MLP, the zero-initialised linear actor,
    RL-PID from the box centre and, at PID's caps, from the searched gains, both at
    ``rlpid_sr``), Table III (the `pid` and `full` subsets, identically trained)."""
    t1 = {"rows": [_row(f"PID, v_max {c}", "pid", "pid", c, s, cont=2.6, gains=g)
                   for c, s, g in zip(CAPS, PID_SR, PID_GAINS)]
          + [_row("RL (full obs), v_max 0.5", "rl", "full", 0.5, 100.0, cont=1.5)]}
    searched = dict(zip(CAPS, PID_GAINS))
    t2 = {"rows": [_row(f"RL (pid obs), {c}", "rl", "pid", c, s, cont=cont)
                   for c, s in zip(CAPS, mlp_sr)]
          + [_row(f"RL linear (pid obs), {c}", "rl", "pid", c, s, cont=cont, actor="linear",
                  learned_pid={"kp": [3.0] * 5, "ti": [1.0] * 5, "td": [1.0] * 5, "bias": [0.0] * 5})
             for c, s in zip(CAPS, linear_sr)]
          + [_pid_row(f"RL-PID (pid obs, from the box centre), {c}", c, s, cont, CENTRE,
                      searched[c] if reached and c in searched else CENTRE)
             for c, s in zip(CAPS, rlpid_sr)]
          + [_pid_row(f"RL-PID (pid obs, from the searched gains), {c}", c, s, cont, g, g)
             for c, s, g in zip(CAPS[:3], rlpid_sr, PID_GAINS)]}
    t3 = {"rows": [_row(f"RL ({o} obs), v_max 0.5", "rl", o, 0.5, s, cont=1.5)
                   for o, s in zip(("pid", "full"), subsets_sr)]}
    return t1, t2, t3


def test_report_verdicts_paper_shape():
    """The paper's outcome: neither tuning nor the nonlinear map helps, information does.
    With no cap every controller fails: that cap carries no verdict."""
    s = hypotheses.sentences(*_tables(rlpid_sr=(100.0, 60.0, 15.0, 2.0),
                                   mlp_sr=(100.0, 60.0, 15.0, 2.0)))
    assert "is not supported" in s[0] and "is not supported" in s[1] and "is supported" in s[2]
    assert "no cap: no verdict (every controller fails" in s[1]
    # H1 names what was compared, from which start, and whether the optimiser reached the
    # searched gains (here it stayed at the centre: the log gap stays as it was).
    assert "from 2 start(s) (from the box centre; from the searched gains)" in s[0]
    assert "so it did not reach them" in s[0] and "so it reached them" not in s[0]
    assert "zero-initialised linear actor" in s[0]
    reached = hypotheses.sentences(*_tables(rlpid_sr=(100.0, 60.0, 15.0, 2.0),
                                         mlp_sr=(100.0, 60.0, 15.0, 2.0), reached=True))[0]
    assert "so it reached them" in reached and "so it did not reach them" not in reached


def test_report_verdicts_opposite_shape():
    """Tuning helps at every cap, the MLP beats every linear controller but at v_max 0.1,
    information not."""
    s = hypotheses.sentences(*_tables(rlpid_sr=(100.0, 90.0, 60.0, 20.0),
                                   mlp_sr=(100.0, 100.0, 95.0, 90.0), subsets_sr=(100.0, 100.0),
                                   cont=1.0))
    assert "**H1** (" in s[0] and ") is supported" in s[0]
    assert ") is mixed (holds at v_max 0.3, v_max 0.5, no cap; not at v_max 0.1)" in s[1]
    assert "is not supported (level)" in s[2]


def test_failed_trainings_carry_no_verdict():
    """A trained row whose every seed ends early in most nominal episodes is a failed
    training: left out of the best-of and of every verdict, named in the sentence."""
    t1, t2, t3 = _tables(rlpid_sr=(100.0, 90.0, 60.0, 20.0), mlp_sr=(100.0, 100.0, 95.0, 90.0))
    for r in t2["rows"]:
        if r["v_max"] is None and r["actor"] == "mlp":
            r["FR"] = {"mean": 100.0, "per_seed": [100.0] * 5}
        if r["v_max"] == 0.3 and r["actor"] == "pid":
            r["FR"] = {"mean": 90.0, "per_seed": [60.0, 100.0, 95.0, 100.0, 95.0]}
    assert results.training_failed(next(r for r in t2["rows"] if r["v_max"] is None))
    s = hypotheses.sentences(t1, t2, t3)
    assert "no cap: no verdict (the MLP's training failed)" in s[1]
    assert "v_max 0.3: no verdict (every RL-PID row's training failed)" in s[0]
    t3["rows"][0]["FR"] = {"mean": 100.0, "per_seed": [100.0] * 5}
    assert "has no verdict: the training of RL (pid obs), v_max 0.5 failed" in hypotheses.sentences(t1, t2, t3)[2]
    not_all = dict(t2["rows"][0], FR={"mean": 60.0, "per_seed": [100.0, 100.0, 100.0, 0.0, 100.0]})
    assert not results.training_failed(not_all)  # one seed works: a finding, not a failure
    assert not results.training_failed(dict(t1["rows"][0], FR={"mean": 100.0, "per_seed": [100.0]}))
    # Every MLP row failed: no cap is judged, so H2 has no verdict (not "supported").
    for r in t2["rows"]:
        if r["actor"] == "mlp":
            r["FR"] = {"mean": 100.0, "per_seed": [100.0] * 5}
    h2 = hypotheses.sentences(t1, t2, t3)[1]
    assert h2.startswith("**H2** (a nonlinear map of the same inputs is the advantage) has no "
                         "verdict. Per cap, the MLP vs the best linear controller on the same "
                         "inputs: v_max 0.1: no verdict (the MLP's training failed);"), h2


def test_overlapping_intervals_are_level():
    """A big mean difference whose seed intervals overlap is no verdict either way."""
    wide = _row("RL (pid obs), v_max 0.3", "rl", "pid", 0.3, 75.0, spread=20.0)
    narrow = _row("RL linear (pid obs), v_max 0.3", "rl", "pid", 0.3, 60.0, actor="linear")
    assert results.compare(wide, narrow).sign == 0
    assert results.compare(dict(wide, SR=narrow["SR"] | {"per_seed": [75.0] * 5}), narrow).sign == 1


def test_report_without_tables_says_so():
    s = hypotheses.sentences(None, None, None)
    assert all("cannot be judged yet" in x for x in s)


def test_the_ablation_ends_with_this_runs_rows_only(tmp_path):
    """`make ablation H=H2` after an H1 run into the same table: the rows H1 merged there
    are neither shown nor judged, and the budget is this run's."""
    h1 = _row("RL-PID (pid obs, from the searched gains), v_max 0.1", "rl", "pid", 0.1, 100.0,
              actor="pid", env_steps_per_seed=300_000)
    mlp = _row("RL (pid obs), v_max 0.1", "rl", "pid", 0.1, 100.0, cont=1.5,
               env_steps_per_seed=900_000)
    for r in (h1, mlp):  # format_table shows mean ± std
        r.update({k: dict(r[k], std=0.0) for k in ("SR", "SE_mm", "CONT_s", "CLIT_s", "FR")})
    doc = {"rows": [h1, mlp]}
    cfg = training.rpo.TrainConfig(num_seeds=1, total_env_steps=1_000_000)
    lines = ablation.verdict_lines("H2", doc, cfg, "cpu", tmp_path / "table2.json",
                                   keys=[results.row_key(mlp)])
    text = "\n".join(lines)
    assert mlp["name"] in text and h1["name"] not in text
    assert "900,000 env steps per run" in text and "**H2**" in text
    shown_all = "\n".join(ablation.verdict_lines("H2", doc, cfg, "cpu", tmp_path / "t.json"))
    assert h1["name"] in shown_all  # without names: every row of the file


def test_the_h1_run_ends_with_the_gap_decomposition_at_its_caps(tmp_path):
    """`make ablation H=H1` (cpu: caps 0.1 and 0.5): its RL-PID rows on the ladder beside the
    committed PID rows, the steps it lacks named with their targets, the ladder's verdicts."""
    rows = [_row(f"RL-PID (pid obs, from the searched gains), v_max {c}", "rl", "pid", c, sr,
                 actor="pid", tag=ablation.SEARCHED_TAG, env_steps_per_seed=300_000, std=0.0)
            for c, sr in ((0.1, 100.0), (0.5, 5.0))]
    for r in rows:
        r.update({k: dict(r[k], std=0.0) for k in ("SR", "SE_mm", "CONT_s", "CLIT_s", "FR")})
    cfg = training.rpo.TrainConfig(num_seeds=1, total_env_steps=1_200_000)
    text = "\n".join(ablation.verdict_lines("H1", {"rows": rows}, cfg, "cpu", tmp_path / "t.json"))
    assert "== The gap decomposition at v_max 0.1 and v_max 0.5" in text
    assert "v_max 0.3" not in text.split("== The gap decomposition")[1]
    assert f"| 2. RL-tuned PID (best of its starts) | {rows[1]['name']} | RPO, 0.3M env steps per seed, 5 seed(s) |" in text
    assert "| 3. best PID any tuner finds | PID, v_max 0.5 |" in text  # the committed row
    # SR 5 vs the committed PID's 44: the RL-tuned PID is worse than the best PID at 0.5.
    vs_best = [x for x in text.splitlines() if x.startswith("**H1** (RL-tuned PID vs the best")][0]
    assert "is worse than PID, v_max 0.5" in vs_best
    assert "**H2** (MLP vs" not in text  # the ladder's verdicts on H1 only    assert "MLP on PID's inputs at v_max 0.1 and v_max 0.5: `make ablation-gpu H=H2`" in text

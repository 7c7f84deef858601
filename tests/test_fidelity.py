"""The solver-limit comparison: a row is within its committed interval (with make eval's
rounding allowance) or not, and the fastest setting that keeps every row is chosen."""

from __future__ import annotations

from ballbeam_mjx import results
from ballbeam_mjx.cli import main
from ballbeam_mjx.config import PhysicsConfig
from ballbeam_mjx.experiments.physics_setting import Setting, parse
from ballbeam_mjx.experiments import fidelity, sim2sim


def _row(sr, cont, se=2.0, seeds=1):
    st = lambda m: results.stat([m] * seeds, episode_ci=[m - 1.0, m + 1.0] if seeds == 1 else None)
    return {"controller": "pid", "obs": "pid", "v_max": 0.3, "SR": st(sr), "CONT_s": st(cont),
            "SE_mm": st(se)}


def test_row_check_reads_the_committed_interval_and_the_allowance():
    row = _row(75.0, 5.0)
    assert all(c["within"] for c in fidelity.row_check(row, {"SR": 75.9, "CONT_s": 5.5, "SE_mm": 2.0}, 10.0).values())
    # SR 77.5: outside [74, 76] plus the 1-point allowance.
    assert not fidelity.row_check(row, {"SR": 77.5, "CONT_s": 5.0, "SE_mm": 2.0}, 10.0)["SR"]["within"]
    assert not fidelity.row_check(row, {"SR": 75.0, "CONT_s": 6.2, "SE_mm": 2.0}, 10.0)["CONT_s"]["within"]


def test_the_fastest_setting_that_keeps_every_row_is_chosen(tmp_path):
    ok, bad = {"within": True}, {"within": False}
    per = {"4/4": {"controllers": [ok, ok], "engines": {"all_hold": True}},
           "1/1u": {"controllers": [ok, bad], "engines": {"all_hold": True}},
           "1/1": {"controllers": [ok, ok], "engines": {"all_hold": False}}}
    assert fidelity.choose(per) == "4/4"
    per["1/1"]["engines"]["all_hold"] = True
    assert fidelity.choose(per) == "1/1"  # faster than 4/4, whatever the dict's order
    per["4/4"]["controllers"] = [bad]
    per["1/1"]["controllers"] = [bad]
    assert fidelity.choose(per) is None
    # Settings measured by separate calls merge into one file, each choice over all of them.
    path = tmp_path / "solver_fidelity.json"
    fidelity.write_setting(path, "4/4", {"controllers": [ok], "engines": {"all_hold": True}})
    doc = fidelity.write_setting(path, "1/1u", {"controllers": [bad], "engines": {"all_hold": True}})
    assert doc["measured"] == ["1/1u", "4/4"] and doc["chosen"] == "4/4"
    doc = fidelity.write_setting(path, "1/1u", {"controllers": [ok], "engines": {"all_hold": True}})
    assert doc["chosen"] == "1/1u"


def test_an_engine_miss_counts_only_as_far_as_the_c_engine_moves_itself():
    row = {"episode_changes": {"SR_changed": 38},
           "c_sensitivity": {"episode_changes": {"SR_changed": 20}}}
    assert sim2sim.explained(row)
    row["c_sensitivity"]["episode_changes"]["SR_changed"] = 18
    assert not sim2sim.explained(row)
    assert not sim2sim.explained({"episode_changes": {"SR_changed": 5}})  # not measured


def test_a_setting_edits_the_limits_the_unroll_and_the_linear_algebra():
    p = Setting(1, 1, True, True).edit(PhysicsConfig())
    assert (p.solver_iterations, p.ls_iterations, p.unroll_substeps, p.small_linalg) == (1, 1, True, True)
    assert [s.name for s in parse("1/1us, 1/1u,4/4")] == ["1/1us", "1/1u", "4/4"]
    assert Setting.from_list([1, 1, True]) == Setting(1, 1, True, False)  # files before the choice
    assert Setting.from_list(Setting(2, 3, False, True).as_list()) == Setting(2, 3, False, True)
    assert Setting(1, 1, True, True).label == "1/1 unrolled, straight-line Cholesky"


def test_bad_solver_limits_are_one_line_and_exit_2(capsys):
    assert main(["solver-fidelity", "--solver-limits", "1/x"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--solver-limits" in err[0]

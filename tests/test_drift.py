"""The drift check: a committed row's recorded config against its make target's preset today."""

from __future__ import annotations

import json

from ballbeam_mjx.config import to_dict
from ballbeam_mjx.experiments import drift, presets


def _rl(train, actor="mlp", command="make paper-gpu (phase train)", **extra):
    return {"controller": "rl", "obs": "full", "v_max": 0.5, "actor": actor, "tag": "",
            "provenance": {"command": command, "config": {"train": train}}, **extra}


def test_a_row_made_with_todays_preset_is_current_and_a_changed_field_is_named():
    today = to_dict(presets.TRAIN["gpu"])
    assert drift.table_rows("table1", {"rows": [_rl(today)]}) == []
    old = dict(today, iterations_per_call=today["iterations_per_call"] + 1, total_env_steps=5)
    [s] = drift.table_rows("table1", {"rows": [_rl(old)]})
    assert set(s.fields) == {"iterations_per_call", "total_env_steps"}
    assert s.fields["total_env_steps"] == (5, today["total_env_steps"]) and s.preset == "gpu"
    # A variant's own fields (curriculum, history, actors) are not a drift ...
    assert drift.table_rows("table1", {"rows": [_rl(dict(today, curriculum=[[0, 0.3]], history=4))]}) == []
    # ... but a row whose actor its program did not record is.
    [s] = drift.table_rows("table2", {"rows": [_rl(dict(to_dict(presets.ablation_plan("gpu", "all").train),
                                                        actors=["mlp"]), actor="linear",
                                                   command="make ablation-gpu H=all")]})
    assert list(s.fields) == ["actors"]


def test_the_preset_is_read_from_the_command():
    assert drift.preset_of("make tune-pid ARGS='--preset gpu-halving'") == "gpu-halving"
    assert drift.preset_of("make paper-gpu (phase train)") == "gpu"
    assert drift.preset_of("make train") == "cpu"
    assert drift.hypothesis_of("make ablation-gpu H=H1") == "H1"


def test_a_preset_name_that_now_means_another_search_is_stale():
    halving = to_dict(presets.PID_SEARCH["gpu-halving"])
    s = drift.search_config("pid_gains.json", "the searched gains", halving, "gpu")
    assert "rungs" in s.fields
    assert drift.search_config("pid_gains.json", "the searched gains", halving, "gpu-halving") is None


def test_noise_trained_rows_are_held_to_the_sensing_preset():
    train = to_dict(presets.SENSING["gpu"].train)
    row = _rl(dict(train, obs_filter=None), noise_trained=True, command="make sensing-gpu")
    [s] = drift.table_rows("table5", {"rows": [row]})
    assert list(s.fields) == ["obs_filter"]
    # The committed policy evaluated in Table V is Table I's training, not the sensing one's.
    assert drift.table_rows("table5", {"rows": [_rl(to_dict(presets.TRAIN["gpu"]),
                                                    command="make sensing-gpu")]}) == []


def test_a_row_made_at_other_solver_limits_is_stale_whatever_its_controller():
    from ballbeam_mjx.config import PhysicsConfig
    today = to_dict(PhysicsConfig())
    pid = {"controller": "pid", "obs": "pid", "v_max": 0.1, "tag": "",
           "provenance": {"command": "make robustness-gpu", "config": {"env": {"physics": today}},
                          "device": "cpu:cpu x1"}}
    assert drift.table_rows("table4", {"rows": [pid]}) == []
    old = dict(today, solver_iterations=today["solver_iterations"] + 3, unroll_substeps=False)
    pid["provenance"]["config"]["env"]["physics"] = old
    [s] = drift.table_rows("table4", {"rows": [pid]})
    assert s.fields == {"physics.solver_iterations": (old["solver_iterations"],
                                                      today["solver_iterations"])}
    rl = _rl(dict(to_dict(presets.TRAIN["gpu"]), total_env_steps=5))
    rl["provenance"]["config"]["env"] = {"physics": old}
    [s] = drift.table_rows("table1", {"rows": [rl]})
    assert set(s.fields) == {"total_env_steps", "physics.solver_iterations"}


def test_a_row_made_with_the_other_cholesky_than_todays_default_on_its_device_is_stale(
        monkeypatch):
    """Where the default Cholesky is straight-line on an accelerator and the library's on
    the CPU (env.STRAIGHT_LINE_BACKENDS = {"gpu"}), a GPU row made with the library's is
    stale and a CPU row is not. A record from before physics_as_run existed ran the library
    unless it set small_linalg."""
    from ballbeam_mjx import env, results
    from ballbeam_mjx.config import EnvConfig, PhysicsConfig
    today = to_dict(PhysicsConfig())
    row = lambda device, **prov: {"controller": "pid", "obs": "pid", "v_max": 0.1, "tag": "",
                                  "provenance": {"command": "make robustness-gpu", "device": device,
                                                 "config": {"env": {"physics": today}}, **prov}}
    gpu, cpu = "gpu:NVIDIA H100 80GB HBM3 x1", "cpu:cpu x1"
    library = results.physics_as_run({"env": EnvConfig()})  # as this (CPU) process ran it
    straight = {"unroll_substeps": True, "small_linalg": True}
    assert library == {"unroll_substeps": False, "small_linalg": False}
    for device in (gpu, cpu):  # today: the library everywhere
        assert drift.table_rows("table4", {"rows": [row(device)]}) == []
        assert drift.table_rows("table4", {"rows": [row(device, physics_as_run=library)]}) == []
        [s] = drift.table_rows("table4", {"rows": [row(device, physics_as_run=straight)]})
        assert s.fields == {"physics.small_linalg": (True, False)}
    monkeypatch.setattr(env, "STRAIGHT_LINE_BACKENDS", frozenset({"gpu"}))
    [s] = drift.table_rows("table4", {"rows": [row(gpu)]})
    assert s.fields == {"physics.small_linalg": (False, True)}
    [s] = drift.table_rows("table4", {"rows": [row(gpu, physics_as_run=library)]})
    assert s.fields == {"physics.small_linalg": (False, True)}
    assert drift.table_rows("table4", {"rows": [row(gpu, physics_as_run=straight)]}) == []
    assert drift.table_rows("table4", {"rows": [row(cpu)]}) == []
    explicit = row(gpu)
    explicit["provenance"]["config"]["env"]["physics"] = dict(today, small_linalg=True)
    assert drift.table_rows("table4", {"rows": [explicit]}) == []


def test_the_report_says_whether_any_row_drifted(tmp_path):
    """The report's drift section: the committed tree current (one line saying so), and a
    table with a row made at another budget listing that row and the field."""
    from ballbeam_mjx import results
    from ballbeam_mjx.experiments import report
    assert report._drift_part(results.RESULTS_DIR)[0] == "### Rows and today's presets"
    old = dict(to_dict(presets.TRAIN["gpu"]), total_env_steps=5)
    (tmp_path / "table1.json").write_text(json.dumps({"rows": [_rl(old, name="RL (full obs), v_max 0.5")]}))
    part = report._drift_part(tmp_path)
    assert part[0].startswith("### Rows made with a config") and "total_env_steps" in "\n".join(part)

"""The bench writes its JSON with the fields the issue fixes, and marks it complete."""

import json
import time
from types import SimpleNamespace

import jax

import pytest

from ballbeam_mjx import rpo
from ballbeam_mjx.experiments import bench, presets
from ballbeam_mjx.experiments.train import Evaluated
from ballbeam_mjx.config import EnvConfig, EvalConfig


@pytest.mark.heavy
def test_bench_writes_complete_json(tmp_path):
    train = rpo.TrainConfig(num_envs=16, unroll_length=4, num_minibatches=2, num_epochs=1,
                            hidden=(16,), iterations_per_call=1, total_env_steps=64, num_seeds=1)
    doc = bench.run((4,), train, None, EvalConfig(episodes=4, duration_s=0.5),
                    out_dir=tmp_path, tag="t", log=lambda *_: None)
    saved = json.loads((tmp_path / "bench_cpu.json").read_text())["phases"]["t"]
    assert saved["complete"] and doc["complete"]
    assert [r["num_envs"] for r in saved["env_rows"]] == [4]
    assert all(r["steps_per_s"] > 0 for r in saved["env_rows"])
    assert saved["train_env_steps_per_s"] > 0 and saved["eval_s"] > 0
    paired = saved["train_call_shares"]["train_to_raw"]  # pairs of calls at the training's batch
    assert paired["num_envs"] == train.num_envs and len(paired["ratios"]) == bench.PAIRS
    assert min(paired["ratios"]) <= paired["median"] <= max(paired["ratios"]) and paired["median"] > 0
    assert saved["time_to_solve_s"] is None and saved["time_to_solve_detail"] == {}
    for key in ("command", "git_commit", "device", "wall_s"):
        assert key in saved["provenance"], key
    assert saved["provenance"]["seeds"] == [0]


def test_gym_phase_puts_the_adapter_beside_the_jax_env(tmp_path):
    """``bench --gym``: the vector env's rate and the JAX step's at the same N, in their
    own phase (N = 2 and the default settings: test_gym_env.py's compiled programs)."""
    bench.run_gym(EnvConfig(), sizes=(2,), out_dir=tmp_path, steps=3, scan=False,
                  log=lambda *_: None)
    saved = json.loads((tmp_path / "bench_cpu.json").read_text())["phases"]["gym"]
    (row,) = saved["gym_rows"]
    assert saved["complete"] and row["num_envs"] == 2
    assert row["gym_steps_per_s"] > 0 and row["jax_step_steps_per_s"] > 0
    assert row["overhead"] == pytest.approx(row["jax_step_steps_per_s"] / row["gym_steps_per_s"])
    assert saved["provenance"]["config"]["sizes"] == [2]


def test_bench_solve_only_skips_the_throughput_phases(tmp_path):
    """A solve-only run leaves the other phases' fields null (never zero) and still writes."""
    train = rpo.TrainConfig(num_envs=16, hidden=(16,), num_seeds=1)
    doc = bench.run((4,), train, None, EvalConfig(episodes=4, duration_s=0.5),
                    out_dir=tmp_path, tag="s", solve_only=True, log=lambda *_: None)
    saved = json.loads((tmp_path / "bench_cpu.json").read_text())["phases"]["s"]
    assert saved["complete"] and doc["env_rows"] == []
    for key in ("env_steps_per_s", "train_env_steps_per_s", "compile_s", "eval_s"):
        assert saved[key] is None, key
    assert saved["provenance"]["config"]["solve_only"] is True


def test_bench_eval_only_times_just_the_evaluation(tmp_path):
    """An eval-only run (for comparing compiler flags) fills eval_s alone, and the
    provenance records the XLA flags it ran under."""
    train = rpo.TrainConfig(num_envs=16, hidden=(16,), num_seeds=1)
    bench.run((4,), train, train, EvalConfig(episodes=4, duration_s=0.5), out_dir=tmp_path,
              tag="e", eval_only=True, log=lambda *_: None)
    saved = json.loads((tmp_path / "bench_cpu.json").read_text())["phases"]["e"]
    assert saved["complete"] and saved["eval_s"] > 0 and saved["env_rows"] == []
    assert saved["train_env_steps_per_s"] is None and saved["time_to_solve_detail"] == {}
    assert saved["provenance"]["config"]["eval_only"] is True
    assert "xla_flags" in saved["provenance"]


def test_time_to_solve_stops_at_the_solving_evaluation(tmp_path, monkeypatch):
    """The clock stops when the solving call's evaluation ends (the trainer's wall_s), not
    after the final evaluation and files that follow; the per-call split is recorded."""
    solving_wall = {}  # seeds: the wall time the trainer reported at the solving call

    def fake_run(env_cfg, cfg, variants, eval_cfg, loop, log=print):
        t0 = time.time()
        time.sleep(0.05)
        n = cfg.num_seeds
        solving_wall[str(n)] = time.time() - t0
        hist = {"wall_s": [0.02, solving_wall[str(n)]], "train_call_s": [0.01, 0.004],
                "eval_call_s": [0.003, 0.002], "env_steps": [10.0, 20.0],
                "eval_sr": [[50.0] * n, [100.0] * n]}
        time.sleep(0.2)  # the final evaluation, checkpoint and plots
        return Evaluated(SimpleNamespace(history=hist, compile_s=0.01, stopped=False))

    monkeypatch.setattr(bench, "train_and_evaluate", fake_run)
    train = rpo.TrainConfig(num_envs=16, hidden=(16,), num_seeds=1)
    bench.run((4,), train, train, EvalConfig(episodes=4, duration_s=0.5), out_dir=tmp_path,
              tag="f", solve_only=True, log=lambda *_: None)
    saved = json.loads((tmp_path / "bench_cpu.json").read_text())["phases"]["f"]
    for n in ("1", "5"):
        d = saved["time_to_solve_detail"][n]
        assert d["solved"] and d["wall_s"] == solving_wall[n], (d, solving_wall)
        assert d["after_solve_s"] >= 0.2 and d["calls"] == 2
        assert abs(d["training_s"] - 0.004) < 1e-9 and abs(d["evaluations_s"] - 0.005) < 1e-9
        assert abs(d["other_s"] - (d["wall_s"] - 0.014 - 0.005)) < 1e-9
        assert len(d["load_avg_1min"]) == 2 and d["final_sr"] is None  # no final rows faked
    assert saved["time_to_solve_s"] == saved["time_to_solve_detail"]["1"]["wall_s"]
    assert len(saved["time_to_solve_detail"]["5"]["seeds"]) == 5


def test_one_bench_file_per_device_keeps_every_phase(tmp_path):
    path = tmp_path / "bench_cpu.json"
    bench.write_phase(path, "b", {"eval_s": 2.0})
    whole = bench.write_phase(path, "a", {"eval_s": 1.0})
    assert json.loads(path.read_text()) == whole
    assert whole["phases"] == {"a": {"eval_s": 1.0}, "b": {"eval_s": 2.0}}
    assert whole["device"].startswith("cpu")


def test_profile_solver_limits_parse_and_reject_bad_input():
    from ballbeam_mjx.config import ConfigError
    from ballbeam_mjx.experiments.physics_setting import Setting, parse
    assert parse("4/4, 1/1u") == (Setting(4, 4, False), Setting(1, 1, True))
    assert parse("1/1us") == (Setting(1, 1, True, True),) and parse("2/2s")[0].small_linalg
    for bad in ("4", "4/x", "0/4", "", "1/1su", "1/1x"):
        with pytest.raises(ConfigError, match="--solver-limits"):
            parse(bad)


def test_profile_counts_the_compiled_program_and_traces_it():
    """The HLO counts see a loop and its fused body; the trace runs the program (a CPU has
    no device stream, so no kernel count) and returns its wall time."""
    import jax
    import jax.numpy as jnp
    from ballbeam_mjx.experiments import profile

    def f(x):
        return jax.lax.while_loop(lambda c: c[1] < 3, lambda c: (jnp.sin(c[0]) * 2.0, c[1] + 1),
                                  (x, 0))[0]
    compiled = jax.jit(f).lower(jnp.ones(8)).compile()
    counts = profile.hlo_counts(compiled.as_text())
    assert counts["while_loops"] >= 1 and counts["fusions"] >= 1
    summary = profile.trace_summary(compiled, (jnp.ones(8),))
    assert summary["wall_s"] > 0 and summary["kernels"] is None


def test_profile_writes_after_every_solver_limit(tmp_path, monkeypatch):
    """A profile cut off after its first solver limit keeps that row (complete: false)."""
    from ballbeam_mjx.experiments import profile
    from ballbeam_mjx.experiments.physics_setting import Setting

    def rollout(env_cfg, limits, sizes, log):
        if limits.iterations == 1:
            raise KeyboardInterrupt  # a time limit, mid-profile
        return {"solver_limits": limits.as_list(), "sizes": {}}
    monkeypatch.setattr(profile, "rollout_profile", rollout)
    monkeypatch.setattr(profile, "eval_profile", lambda *a: {"eval_s": 1.0})
    monkeypatch.setattr(profile, "component_profile", lambda *a: {})
    def train(*args, out, on_part):
        out["full"] = {}
        on_part()
    monkeypatch.setattr(profile, "train_profile", train)
    with pytest.raises(KeyboardInterrupt):
        profile.run_profile(presets.TRAIN["smoke"], out_dir=tmp_path,
                            limits=(Setting(4, 4, False), Setting(1, 1, False, True)),
                            log=lambda *_: None)
    doc = json.loads(bench.bench_path(tmp_path).read_text())["phases"]["profile"]
    assert doc["complete"] is False
    assert [r["solver_limits"] for r in doc["profile"]] == [[4, 4, False, False]]
    assert doc["provenance"]["config"]["solver_limits"] == [[4, 4, False, False],
                                                            [1, 1, False, True]]
    assert doc["profile"][0]["training"] == {"full": {}} and "git_commit" in doc["provenance"]


def test_profile_keeps_each_part_of_a_setting_cut_off_midway(tmp_path, monkeypatch):
    """Cut off in the second training call of its only setting, the phase still holds that
    setting's rollout, components, evaluation and first training call (complete: false),
    and the table renders the missing call as '-'."""
    from ballbeam_mjx.experiments import profile
    from ballbeam_mjx.experiments.physics_setting import Setting
    size = {"num_envs": 10, "step_s": 1e-3, "steps_per_s": 1e4, "kernels_per_step": 5.0}
    monkeypatch.setattr(profile, "rollout_profile", lambda *a: {
        "solver_limits": a[1].as_list(), "sizes": {"10": size}})
    monkeypatch.setattr(profile, "component_profile", lambda *a: {})
    monkeypatch.setattr(profile, "eval_profile", lambda *a: {"eval_s": 1.0, "eval_first_call_s": 9.0})

    def train(*args, out, on_part):
        out["full"] = {"call_s": 2.0, "first_call_s": 20.0, "env_steps_per_s": 1e6}
        on_part()
        raise KeyboardInterrupt  # the time limit, in the one-minibatch call
    monkeypatch.setattr(profile, "train_profile", train)
    with pytest.raises(KeyboardInterrupt):
        profile.run_profile(presets.TRAIN["smoke"], out_dir=tmp_path,
                            limits=(Setting(1, 1, True, True),), log=lambda *_: None)
    doc = json.loads(bench.bench_path(tmp_path).read_text())["phases"]["profile"]
    row, = doc["profile"]
    assert doc["complete"] is False and row["eval_s"] == 1.0 and "components" in row
    assert row["training"] == {"full": {"call_s": 2.0, "first_call_s": 20.0, "env_steps_per_s": 1e6}}
    line = profile.table_md(json.loads(bench.bench_path(tmp_path).read_text())).splitlines()[-1]
    assert line.endswith("| 1.00 s | – | 9.0 s / 20.0 s |")


def test_profile_component_programs_keep_the_batch(env):
    """The step's pieces as separate programs (the SE(3) controller, the policy, the
    empty scan) run on a batch of states and hand back a batch of the same shapes (the
    MuJoCo-steps piece is env.step's physics, timed only on the GPU)."""
    from ballbeam_mjx.experiments import profile
    state = bench.reset_batch(env, 2)
    programs = profile._component_programs(env, presets.TRAIN["smoke"])
    assert set(programs) == {"physics", "controller", "policy", "scan"}
    for name in ("controller", "policy", "scan"):
        out = jax.block_until_ready(programs[name](state))
        assert jax.tree_util.tree_structure(out) == jax.tree_util.tree_structure(state)
        assert all(a.shape == b.shape for a, b in zip(jax.tree_util.tree_leaves(out),
                                                      jax.tree_util.tree_leaves(state)))


def test_bad_solve_seeds_are_one_line_and_exit_2(capsys):
    from ballbeam_mjx.cli import main
    assert main(["bench", "--preset", "gpu", "--solve-only", "--solve-seeds", "0,x"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--solve-seeds" in err[0]

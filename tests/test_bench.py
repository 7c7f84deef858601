"""The bench writes its JSON with the fields the issue fixes, and marks it complete."""

import json

from ballbeam_mjx import bench, rpo
from ballbeam_mjx.config import EvalConfig


def test_bench_writes_complete_json(tmp_path):
    train = rpo.TrainConfig(num_envs=16, unroll_length=4, num_minibatches=2, num_epochs=1,
                            hidden=(16,), iterations_per_call=1, total_env_steps=64, num_seeds=1)
    doc = bench.run((4,), train, None, EvalConfig(episodes=4, duration_s=0.5),
                    out_dir=tmp_path, tag="t", log=lambda *_: None)
    saved = json.loads((tmp_path / "bench_cpu_t.json").read_text())
    assert saved["complete"] and doc["complete"]
    assert [r["num_envs"] for r in saved["env_rows"]] == [4]
    assert all(r["steps_per_s"] > 0 for r in saved["env_rows"])
    assert saved["train_env_steps_per_s"] > 0 and saved["eval_s"] > 0
    assert saved["time_to_solve_s"] is None and saved["time_to_solve_detail"] == {}
    for key in ("command", "git_commit", "device", "wall_s"):
        assert key in saved["provenance"], key
    assert saved["provenance"]["seeds"] == [0]


def test_bench_solve_only_skips_the_throughput_phases(tmp_path):
    """A solve-only run leaves the other phases' fields null (never zero) and still writes."""
    train = rpo.TrainConfig(num_envs=16, hidden=(16,), num_seeds=1)
    doc = bench.run((4,), train, None, EvalConfig(episodes=4, duration_s=0.5),
                    out_dir=tmp_path, tag="s", solve_only=True, log=lambda *_: None)
    saved = json.loads((tmp_path / "bench_cpu_s.json").read_text())
    assert saved["complete"] and doc["env_rows"] == []
    for key in ("env_steps_per_s", "train_env_steps_per_s", "compile_s", "eval_s"):
        assert saved[key] is None, key
    assert saved["provenance"]["config"]["solve_only"] is True

"""The preset sweep (experiments/sweep.py): each candidate's parts land in one file, a part
already measured at this commit is skipped, and the table and the quality bar read the
file's numbers."""

import json

import pytest

from ballbeam_mjx.config import ConfigError, EnvConfig, EvalConfig
from ballbeam_mjx.experiments import presets, sweep

SMOKE_EVAL = EvalConfig(episodes=2, duration_s=0.5)


def test_first_solved_steps_is_the_first_evaluation_where_every_seed_is_solved():
    hist = {"env_steps": [10, 20, 30, 40], "eval_sr": [[0, 0], [100, 50], [100, 100], [90, 100]]}
    assert sweep.first_solved_steps(hist) == 30
    assert sweep.first_solved_steps({"env_steps": [10], "eval_sr": [[99.0]]}) is None


def test_the_quality_bar_needs_every_seed_solved_and_both_means_under_the_bars():
    q = {"final": {"SR": {"mean": 100.0, "per_seed": [100.0, 100.0]},
                   "SE_mm": {"mean": 1.5}, "CONT_s": {"mean": 1.4}}}
    assert sweep.solved_quality(q, se_mm=2.0, cont_s=1.5)
    assert not sweep.solved_quality(q, se_mm=1.0, cont_s=1.5)
    q["final"]["SR"]["per_seed"] = [100.0, 99.5]
    assert not sweep.solved_quality(q, se_mm=2.0, cont_s=1.5)
    assert not sweep.solved_quality({}, se_mm=2.0, cont_s=1.5)


@pytest.mark.heavy
def test_sweep_records_each_part_once_per_commit(tmp_path, monkeypatch):
    fake_speed = {"raw_env_steps_per_s": 100.0, "train_env_steps_per_s": 80.0,
                  "train_over_raw": 0.8, "compile_s": 1.0, "shares": {"update": 0.2},
                  "machine": {}, "device": "cpu"}
    calls = []
    monkeypatch.setattr(sweep, "speed", lambda *a, **k: calls.append(a) or dict(fake_speed))
    cands = {"smoke": presets.SWEEP["smoke"]["smoke"]}
    path, lines = tmp_path / "preset_sweep.json", []
    sweep.run(cands, "smoke", EnvConfig(), SMOKE_EVAL, path=path, log=lines.append)
    doc = json.loads(path.read_text())
    cand = doc["presets"]["smoke"]["smoke"]
    assert set(cand) == {"quality", "speed"} and list(cand["speed"]) == ["cpu"]
    q = cand["quality"]
    assert q["env_steps_per_seed"] >= cands["smoke"].total_env_steps
    assert set(q["final"]) >= {"SR", "SE_mm", "CONT_s"} and q["provenance"]["git_commit"]
    table = sweep.table_md(doc, "smoke").splitlines()
    assert len(table) == 3 and table[2].startswith("| smoke | 1 x 2 | 16 |") and "80%" in table[2]
    assert table[2].endswith("| CPU | CPU |")
    lines.clear()
    sweep.run(cands, "smoke", EnvConfig(), SMOKE_EVAL, path=path, log=lines.append)
    assert sum("skipped" in ln for ln in lines) == 2 and len(calls) == 1


def test_unknown_candidate_is_an_error(tmp_path):
    with pytest.raises(ConfigError, match="unknown sweep candidate"):
        sweep.run(presets.SWEEP["smoke"], "smoke", EnvConfig(), SMOKE_EVAL, only=["nope"],
                  path=tmp_path / "s.json")


def test_every_preset_is_one_of_its_measured_candidates():
    import dataclasses
    for name in ("cpu", "gpu"):
        today = presets.TRAIN[name]
        assert any(dataclasses.replace(c, num_seeds=today.num_seeds) == today
                   for c in presets.SWEEP[name].values()), name

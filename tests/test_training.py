"""The training job as a user meets it: a run killed after an iteration (SIGKILL, a real
process kill) and resumed gives bitwise the same policy and metrics as the same run
uninterrupted; --fresh starts over; TensorBoard events are written and read back; damaged
checkpoints fall back or fail with one line."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ballbeam_mjx import checkpoint, training
from ballbeam_mjx.config import REPO_ROOT, ConfigError, EnvConfig, EvalConfig
from ballbeam_mjx.experiments import presets
from ballbeam_mjx.tensorboard import read_scalars

# 6 jitted calls of one iteration each; every evaluation 4 episodes x 0.5 s.
ARGS = ["train", "--preset", "smoke", "--steps", "768", "--episodes", "4",
        "--set", "eval.duration_s=0.5"]


def _train(run_dir, *extra) -> subprocess.Popen:
    """The train command in its own process; it shares the session's compilation cache
    (conftest), so the second and third runs load the programs the first one compiled."""
    env = dict(os.environ, PYTHONPATH=str(REPO_ROOT))
    return subprocess.Popen([sys.executable, "-m", "ballbeam_mjx", *ARGS, "--run-dir",
                             str(run_dir), *extra], cwd=REPO_ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _finish(proc: subprocess.Popen) -> str:
    out, err = proc.communicate(timeout=900)
    assert proc.returncode == 0, err[-3000:]
    return out


def _kill_after_checkpoint(proc: subprocess.Popen, run_dir, call: int) -> None:
    """SIGKILL the run as soon as the checkpoint after ``call`` calls is complete."""
    deadline = time.time() + 900
    while call not in checkpoint.steps(run_dir):
        assert proc.poll() is None, proc.communicate()[1][-3000:]
        assert time.time() < deadline
        time.sleep(0.05)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()


def test_killed_and_resumed_run_equals_the_uninterrupted_run(tmp_path):
    whole, cut = tmp_path / "whole", tmp_path / "cut"
    _finish(_train(whole, "--fresh"))
    proc = _train(cut, "--fresh")
    _kill_after_checkpoint(proc, cut, 2)
    assert proc.returncode == -signal.SIGKILL and not (cut / "table1.json").exists()
    # Without resume the checkpoints are never overwritten silently (refused at once).
    with pytest.raises(ConfigError, match="--resume"):
        training.train(EnvConfig(), presets.TRAIN["smoke"], [training.Variant()], EvalConfig(),
                       loop=training.Loop(run_dir=cut))
    out = _finish(_train(cut, "--resume"))
    assert "resumed" in out or "[   3/6]" in out

    a, b = (json.loads((d / "table1.json").read_text())["rows"][0] for d in (whole, cut))
    for key in ("SR", "SE_mm", "CONT_s", "CLIT_s", "FR"):
        assert a[key] == b[key], key
    assert (whole / "rl_full.msgpack").read_bytes() == (cut / "rl_full.msgpack").read_bytes()
    hist = [json.loads((d / "checkpoints" / "6" / "extra" / "metadata").read_text())["history"]
            for d in (whole, cut)]
    for key in ("env_steps", "reward_per_step", "episode_return", "failure_rate", "eval_sr"):
        assert hist[0][key] == hist[1][key], key

    # TensorBoard: every iteration's loss terms, return, failure rate, e_goal and the
    # monitoring SR once per call, readable back.
    scalars = read_scalars(whole / "tensorboard")
    for tag in ("policy_loss", "v_loss", "entropy_loss", "total_loss", "episode_return",
                "failure_rate", "e_goal", "reward_per_step"):
        steps = [s for s, _ in scalars[f"run0/{tag}"]]
        assert steps == list(range(1, 7)), tag
    assert len(scalars["run0/monitor_sr"]) == 6
    np.testing.assert_allclose([v for _, v in scalars["run0/reward_per_step"]],
                               [x[0] for x in hist[0]["reward_per_step"]], rtol=1e-6)

    # --fresh removes the earlier run's checkpoints and results before it starts.
    assert main_fresh_clears(whole)


def main_fresh_clears(run_dir) -> bool:
    from ballbeam_mjx.experiments.train import clear_run
    (run_dir / "stale.txt").write_text("kept")  # not ours: left alone
    clear_run(run_dir)
    left = sorted(p.name for p in run_dir.iterdir())
    return left == ["stale.txt"]


def test_damaged_newest_checkpoint_falls_back_with_a_warning(tmp_path):
    tree = {"w": jnp.arange(4.0), "empty": jnp.zeros((0, 3)), "k": jnp.asarray(7, jnp.int32)}
    meta = {"config": {"a": 1}, "seeds": [0]}
    for call in (1, 2):
        checkpoint.save(tmp_path, call, jax_add(tree, call), {"env_steps": [call]}, meta)
    assert checkpoint.steps(tmp_path) == [1, 2]
    call, got, hist = checkpoint.restore(tmp_path, tree, meta)
    assert call == 2 and hist == {"env_steps": [2]} and got["empty"].shape == (0, 3)
    # Uncommitted, like a fresh state: a committed leaf is another cache key (a recompile).
    assert not any(x.committed for x in jax.tree_util.tree_leaves(got))
    np.testing.assert_array_equal(got["w"], np.arange(4.0) + 2)
    for f in (tmp_path / "checkpoints" / "2").rglob("*"):
        if f.is_file() and "extra" not in f.parts:
            f.write_bytes(b"garbage")
    with pytest.warns(UserWarning, match="damaged"):
        call, got, _ = checkpoint.restore(tmp_path, tree, meta)
    assert call == 1 and int(got["k"]) == 8
    with pytest.raises(ConfigError, match="another config"):
        checkpoint.restore(tmp_path, tree, {"config": {"a": 2}})
    for f in (tmp_path / "checkpoints" / "1").rglob("*"):
        if f.is_file() and "extra" not in f.parts:
            f.write_bytes(b"garbage")
    with pytest.raises(ConfigError, match="corrupt checkpoints"):
        checkpoint.restore(tmp_path, tree, meta)
    with pytest.raises(ConfigError, match="no checkpoint"):
        checkpoint.restore(tmp_path / "empty", tree, meta)


def jax_add(tree, x):
    return {k: v + x if v.size else v for k, v in tree.items()}


def test_monitoring_uses_its_own_seed(monkeypatch):
    """The evaluation seed is touched only by the final evaluation."""
    from ballbeam_mjx.constants import EVAL_SEED, MONITOR_SEED
    from ballbeam_mjx.experiments import train

    seen = {}

    def fake_train(env_cfg, cfg, variants, monitor_cfg, progress_fn=None, loop=None):
        seen["monitor"] = monitor_cfg
        raise ConfigError("stop here")

    monkeypatch.setattr(training, "train", fake_train)
    with pytest.raises(ConfigError, match="stop here"):
        train.train_and_evaluate(EnvConfig(), presets.TRAIN["smoke"], [training.Variant()],
                                 EvalConfig(), log=lambda *a: None)
    assert MONITOR_SEED != EVAL_SEED and seen["monitor"].seed == MONITOR_SEED
    assert seen["monitor"].episodes == presets.TRAIN["smoke"].eval_episodes


def test_training_stops_once_the_monitor_says_solved(tmp_path, monkeypatch):
    """make train's stop (presets.STOP_WHEN_SR, the cpu preset's): training ends after the
    first call whose monitoring SR reaches it, then the final evaluation runs and the row,
    checkpoint and policy are written as for a full run. The GPU preset trains its budget."""
    import dataclasses
    from ballbeam_mjx.experiments import train

    seen = []

    def fake_monitor(env, controller, cfg, caps):
        def sr(ts):  # unsolved at the first call, solved from the second on
            seen.append(float(np.asarray(ts.env_steps)[0]))
            return [presets.STOP_WHEN_SR["cpu"] if len(seen) >= 2 else 0.0] * caps.shape[0]
        return sr

    monkeypatch.setattr(training, "_monitor", fake_monitor)
    assert "gpu" not in presets.STOP_WHEN_SR
    cfg = dataclasses.replace(presets.TRAIN["smoke"], total_env_steps=768)  # 6 calls
    run_dir = tmp_path / "run"
    out = train.run(EnvConfig(), cfg, training.Variant(), EvalConfig(episodes=4, duration_s=0.5),
                    run_dir, train.Outputs(table=run_dir / "table1.json",
                                           policy=run_dir / "rl_full.msgpack"),
                    stop_when_sr=presets.STOP_WHEN_SR["cpu"], log=lambda *a: None)
    per_call = cfg.iterations_per_call * cfg.steps_per_iteration
    assert cfg.num_calls == 6 and seen == [per_call, 2 * per_call]
    assert not out["stopped"] and max(checkpoint.steps(run_dir)) == 2
    row = json.loads((run_dir / "table1.json").read_text())["rows"][0]
    assert row["env_steps_per_seed"] == 2 * per_call and (run_dir / "rl_full.msgpack").exists()

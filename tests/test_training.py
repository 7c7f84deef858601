"""The training loop's parts: damaged checkpoints fall back or fail with one line, the
monitor's own seed, the stop once solved (and a resume after it). Kills and resumes of
the whole job, --fresh and TensorBoard: tests/test_faults.py."""

from __future__ import annotations

import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ballbeam_mjx import checkpoint, rpo, runlock, training
from ballbeam_mjx.config import ConfigError, EnvConfig, EvalConfig
from ballbeam_mjx.experiments import presets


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
    """The loop's stop (``--stop-sr``, the ablation's CPU plans, the GPU bench's time to
    solve): training ends after the first call whose monitoring SR reaches it, then the
    final evaluation runs and the row, checkpoint and policy are written as for a full run."""
    import dataclasses
    from ballbeam_mjx.experiments import train

    seen, STOP = [], 100.0

    def fake_monitor(env, controller, cfg, caps, key=None):
        def monitor(ts):  # unsolved at the first call, solved from the second on
            seen.append(float(np.asarray(ts.env_steps)[0]))
            sr = STOP if len(seen) >= 2 else 0.0
            return {"SR": [sr] * caps.shape[0], "SE_mm": [1.0] * caps.shape[0],
                    "CONT_s": [1.0] * caps.shape[0]}
        return monitor

    monkeypatch.setattr(training, "_monitor", fake_monitor)
    cfg = dataclasses.replace(presets.TRAIN["smoke"], total_env_steps=768)  # 6 calls
    run_dir, lines = tmp_path / "run", []
    out = train.run(EnvConfig(), cfg, training.Variant(), EvalConfig(episodes=4, duration_s=0.5),
                    run_dir, train.Outputs(table=run_dir / "table1.json",
                                           policy=run_dir / "rl_full.msgpack"),
                    stop_when_sr=STOP, log=lines.append)
    per_call = cfg.iterations_per_call * cfg.steps_per_iteration
    assert cfg.num_calls == 6 and seen == [per_call, 2 * per_call]
    assert isinstance(out, train.Evaluated) and not out.stopped
    assert max(checkpoint.steps(run_dir)) == 2
    row = json.loads((run_dir / "table1.json").read_text())["rows"][0]
    assert row["env_steps_per_seed"] == 2 * per_call and (run_dir / "rl_full.msgpack").exists()
    # The written row names its policy file; the returned rows were not changed to say so.
    assert row["policy"].endswith("rl_full.msgpack") and "policy" not in out.rows[0]
    # The PPO diagnostics: per call in the history, in each progress line.
    for key in rpo.DIAGNOSTICS:
        assert len(out.history[key]) == 2 and np.isfinite(out.history[key]).all(), key
    progress = [x for x in lines if x.startswith("[")]
    assert len(progress) == 2 and all(" KL " in x and " clip " in x and " EV " in x
                                      for x in progress)
    # Resumed after the stop (killed while writing, say): nothing more is trained, the
    # final evaluation and the outputs are the same.
    policy = (run_dir / "rl_full.msgpack").read_bytes()
    again = train.run(EnvConfig(), cfg, training.Variant(), EvalConfig(episodes=4, duration_s=0.5),
                      run_dir, train.Outputs(table=run_dir / "table1.json",
                                             policy=run_dir / "rl_full.msgpack"),
                      resume=True, stop_when_sr=STOP, log=lambda *a: None)
    assert seen == [per_call, 2 * per_call] and max(checkpoint.steps(run_dir)) == 2
    assert [{k: r[k] for k in ("SR", "SE_mm", "CONT_s", "CLIT_s", "FR")} for r in again.rows] \
        == [{k: r[k] for k in ("SR", "SE_mm", "CONT_s", "CLIT_s", "FR")} for r in out.rows]
    assert (run_dir / "rl_full.msgpack").read_bytes() == policy


def test_a_run_ends_when_solved_or_on_a_plateau():
    """training.finished: every run solved, or (plateau_calls = 2) without a gain of
    PLATEAU_GAIN SR points in its last 2 calls."""
    loop = training.Loop(stop_when_sr=100.0, plateau_calls=2)
    gain = training.PLATEAU_GAIN
    hist = lambda *calls: {"eval_sr": [list(c) for c in calls]}
    assert training.finished(hist([100.0, 100.0]), loop)
    assert not training.finished(hist([100.0, 50.0]), loop)  # too few calls for a plateau
    stalled = hist([100.0, 50.0], [100.0, 50.0 + gain / 2], [100.0, 50.0])
    assert training.finished(stalled, loop)
    rising = hist([100.0, 50.0], [100.0, 50.0], [100.0, 50.0 + gain])
    assert not training.finished(rising, loop)
    assert not training.finished(stalled, training.Loop(stop_when_sr=100.0))  # no plateau rule


def test_training_in_a_run_directory_needs_the_jobs_hold(tmp_path):
    """The job takes its run directory's lock once; training there without it is refused
    before anything is built or written."""
    loop = training.Loop(run_dir=tmp_path / "run")
    with pytest.raises(RuntimeError, match="not held"):
        training.train(EnvConfig(), presets.TRAIN["smoke"], [training.Variant()], EvalConfig(),
                       loop=loop)
    assert not (tmp_path / "run").exists()
    with runlock.hold(loop.run_dir):
        runlock.require(loop.run_dir)  # held: passes

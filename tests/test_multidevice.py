"""Runs (seeds x caps) sharded over 4 forced host devices give the same per-run results
as on one device (the code path a multi-GPU machine takes)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import pytest

from ballbeam_mjx.config import REPO_ROOT

SCRIPT = textwrap.dedent("""
    import dataclasses, json, sys
    import jax
    from ballbeam_mjx import training
    from ballbeam_mjx.config import EnvConfig, EvalConfig
    from ballbeam_mjx.experiments import presets, train
    smoke = presets.TRAIN["smoke"]
    cfg = dataclasses.replace(smoke, num_seeds=2, eval_episodes=4,
                              total_env_steps=2 * smoke.steps_per_iteration)
    variants = [training.Variant("pid", 0.1), training.Variant("pid", 0.5)]
    out = train.train_and_evaluate(EnvConfig(), cfg, variants, EvalConfig(episodes=4, duration_s=0.5),
                                   training.Loop(run_dir=sys.argv[1]), log=lambda *a: None)
    sharding = jax.tree_util.tree_leaves(out["result"].ts.params)[0].sharding
    print(json.dumps({"devices": jax.device_count(),
                      "n_shards": len(sharding.device_set),
                      "rows": [[r["SE_mm"]["per_seed"], r["CLIT_s"]["per_seed"]] for r in out["rows"]],
                      "reward": out["history"]["reward_per_step"]}))
""")


def _start(tmp_path, devices: int) -> subprocess.Popen:
    flags = f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count={devices}"
    env = dict(os.environ, PYTHONPATH=str(REPO_ROOT), XLA_FLAGS=flags.strip())  # + the suite's
    return subprocess.Popen([sys.executable, "-c", SCRIPT, str(tmp_path / f"run{devices}")],
                            cwd=REPO_ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=env)


def _result(proc: subprocess.Popen) -> dict:
    out, err = proc.communicate(timeout=900)
    assert proc.returncode == 0, err[-2000:]
    return json.loads(out.strip().splitlines()[-1])


@pytest.mark.heavy
def test_sharded_runs_match_one_device(tmp_path):
    procs = [_start(tmp_path, 1), _start(tmp_path, 4)]  # side by side: compiling is mostly serial
    try:
        one, four = (_result(p) for p in procs)
    finally:  # a failed or timed-out run must not leave the other one running
        for p in procs:
            p.kill()
            p.wait()
    assert one["devices"] == 1 and four["devices"] == 4
    assert four["n_shards"] == 4  # 2 caps x 2 seeds, one run per device
    for (se1, cl1), (se4, cl4) in zip(one["rows"], four["rows"]):
        assert all(abs(a - b) <= 1e-3 * max(1.0, abs(a)) for a, b in zip(se1, se4))
        assert cl1 == cl4
    for a, b in zip(one["reward"], four["reward"]):
        assert all(abs(x - y) <= 1e-4 * max(1.0, abs(x)) for x, y in zip(a, b))

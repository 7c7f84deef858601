"""Runs (seeds x caps) sharded over 4 forced host devices give the same per-run results
as on one device (the code path a multi-GPU machine takes), and a run of that program
gives what the same seed and cap give trained alone (vmapped runs are independent). All
in one process of 4 devices: the one-device run is the same program with its runs left
where jit puts them (``training.shard_runs`` does nothing)."""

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

    def run(name, cfg=cfg, variants=variants):
        out = train.train_and_evaluate(EnvConfig(), cfg, variants, EvalConfig(episodes=4, duration_s=0.5),
                                       training.Loop(run_dir=sys.argv[1] + name), log=lambda *a: None)
        sharding = jax.tree_util.tree_leaves(out["result"].ts.params)[0].sharding
        return {"n_shards": len(sharding.device_set),
                "rows": [[r["SE_mm"]["per_seed"], r["CLIT_s"]["per_seed"]] for r in out["rows"]],
                "reward": out["history"]["reward_per_step"]}

    sharded = run("four")
    training.shard_runs = lambda tree, n_runs: tree  # the runs stay on one device
    one = run("one")
    # Seed 1 at cap 0.5 alone: the last of the 4 runs above (variant-major, seed-minor).
    alone = run("alone", dataclasses.replace(cfg, seed=1, num_seeds=1), variants[1:])
    print(json.dumps({"devices": jax.device_count(), "four": sharded, "one": one, "alone": alone}))
""")


def _run(tmp_path, devices: int) -> dict:
    flags = f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count={devices}"
    env = dict(os.environ, PYTHONPATH=str(REPO_ROOT), XLA_FLAGS=flags.strip())  # + the suite's
    proc = subprocess.run([sys.executable, "-c", SCRIPT, str(tmp_path / "run_")], cwd=REPO_ROOT,
                          capture_output=True, text=True, env=env, timeout=900)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


@pytest.mark.heavy
def test_sharded_runs_match_one_device(tmp_path):
    out = _run(tmp_path, 4)
    one, four = out["one"], out["four"]
    assert out["devices"] == 4
    assert four["n_shards"] == 4 and one["n_shards"] == 1  # 2 caps x 2 seeds, one run per device
    for (se1, cl1), (se4, cl4) in zip(one["rows"], four["rows"]):
        assert all(abs(a - b) <= 1e-3 * max(1.0, abs(a)) for a, b in zip(se1, se4))
        assert cl1 == cl4
    for a, b in zip(one["reward"], four["reward"]):
        assert all(abs(x - y) <= 1e-4 * max(1.0, abs(x)) for x, y in zip(a, b))
    # The vmapped program's seed-1, cap-0.5 run (rows[1], seed index 1; run index 3) is
    # that run trained alone, up to float rounding (a batch of 1 vectorises differently).
    alone = out["alone"]
    (se_a, cl_a), (se_v, cl_v) = alone["rows"][0], one["rows"][1]
    assert abs(se_a[0] - se_v[1]) <= 1e-3 * max(1.0, abs(se_v[1]))
    assert abs(cl_a[0] - cl_v[1]) <= 1.0 / 60 + 1e-6  # at most one 60 Hz step
    for a, b in zip(alone["reward"], one["reward"]):
        assert abs(a[0] - b[3]) <= 1e-4 * max(1.0, abs(b[3]))

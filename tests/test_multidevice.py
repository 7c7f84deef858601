"""Runs (caps) sharded over 2 forced host devices, one run per device (the code path a
multi-GPU machine takes), give what each run gives trained alone on one device: the
sharded, vmapped program keeps its runs independent, and compiles once for all its
calls. One process of 2 devices; a run of one is left where jit puts it
(``training.shard_runs``), and the two runs alone share one compiled program (the cap is
data). The same process resumes a sharded run, and places run counts the devices do not
divide."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap

import pytest

from ballbeam_mjx.config import REPO_ROOT

DEVICES = 2
SCRIPT = textwrap.dedent("""
    import dataclasses, json, sys
    import jax
    from ballbeam_mjx import runlock, training
    from ballbeam_mjx.config import EnvConfig, EvalConfig
    from ballbeam_mjx.experiments import presets, train
    smoke = presets.TRAIN["smoke"]
    cfg = dataclasses.replace(smoke, num_seeds=1, eval_episodes=4,
                              total_env_steps=2 * smoke.steps_per_iteration)
    variants = [training.Variant("pid", 0.1), training.Variant("pid", 0.5)]
    programs, chunk_program = [], training.chunk_program  # each run's training program
    training.chunk_program = lambda *a: programs.append(chunk_program(*a)) or programs[-1]

    def run(name, variants, **loop):
        with runlock.hold(sys.argv[1] + name):
            out = train.train_and_evaluate(EnvConfig(), cfg, variants,
                                           EvalConfig(episodes=4, duration_s=0.5),
                                           training.Loop(run_dir=sys.argv[1] + name, **loop),
                                           log=lambda *a: None)
        if out.stopped:
            return None
        sharding = jax.tree_util.tree_leaves(out.result.ts.params)[0].sharding
        return {"n_shards": len(sharding.device_set), "calls": cfg.num_calls,
                "compiles": programs[-1]._cache_size(),
                "rows": [[r["SE_mm"]["per_seed"], r["CLIT_s"]["per_seed"]] for r in out.rows],
                "reward": out.history["reward_per_step"]}

    sharded = run("sharded", variants)
    alone = [run(f"alone{i}", [v]) for i, v in enumerate(variants)]
    assert run("cut", variants, stop_after_calls=1) is None  # interrupted after call 1 of 2
    resumed = run("cut", variants, resume=True)
    # A run count the devices do not divide (the runs alone: 1; here 3) is left unsharded.
    tree = lambda n: {"runs": jax.numpy.zeros((n, 4)), "shared": jax.numpy.zeros(())}
    placed = lambda n: [len(x.sharding.device_set) for x in
                        jax.tree_util.tree_leaves(training.shard_runs(tree(n), n))]
    print(json.dumps({"devices": jax.device_count(), "sharded": sharded, "alone": alone,
                      "resumed": resumed, "placed": {n: placed(n) for n in (1, 2, 3, 4)}}))
""")


def _run(tmp_path) -> dict:
    flags = f"{os.environ.get('XLA_FLAGS', '')} --xla_force_host_platform_device_count={DEVICES}"
    env = dict(os.environ, PYTHONPATH=str(REPO_ROOT), XLA_FLAGS=flags.strip())  # + the suite's
    proc = subprocess.run([sys.executable, "-c", SCRIPT, str(tmp_path / "run_")], cwd=REPO_ROOT,
                          capture_output=True, text=True, env=env, timeout=900)
    assert proc.returncode == 0, proc.stderr[-2000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


@pytest.mark.heavy
def test_sharded_runs_match_each_run_alone_and_resume(tmp_path):
    out = _run(tmp_path)
    sharded, alone = out["sharded"], out["alone"]
    assert out["devices"] == DEVICES
    assert sharded["n_shards"] == DEVICES  # 2 caps x 1 seed, one run per device
    assert all(a["n_shards"] == 1 for a in alone)
    # Every call after the first reuses its executable: the sharded state keeps its
    # placements from call to call (training.shard_runs).
    assert sharded["calls"] >= 2 and sharded["compiles"] == 1
    # Up to float rounding (a batch of 1 vectorises differently from a batch of 2).
    for (se_s, cl_s), one in zip(sharded["rows"], alone):
        (se_a, cl_a), = one["rows"]
        assert abs(se_s[0] - se_a[0]) <= 1e-3 * max(1.0, abs(se_a[0]))
        assert abs(cl_s[0] - cl_a[0]) <= 1.0 / 60 + 1e-6  # at most one 60 Hz step
    for run, one in enumerate(alone):
        for s, a in zip(sharded["reward"], one["reward"]):
            assert abs(s[run] - a[0]) <= 1e-4 * max(1.0, abs(a[0]))

    # A sharded run interrupted after its first call and resumed from its checkpoint ends
    # bitwise as the uninterrupted sharded run, still sharded and on one compiled program.
    resumed = out["resumed"]
    assert resumed["n_shards"] == DEVICES and resumed["compiles"] == 1
    assert resumed["rows"] == sharded["rows"] and resumed["reward"] == sharded["reward"]
    # Run counts the 2 devices do not divide (1, as the runs alone above trained, and 3)
    # stay on one device; even counts are split, the shared leaves replicated on both.
    assert out["placed"] == {"1": [1, 1], "2": [2, 2], "3": [1, 1], "4": [2, 2]}

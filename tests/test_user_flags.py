"""Bitwise resume under the flags users run.

tests/conftest.py sets XLA's optimisation level 0 and the older CPU emitters for the whole
suite and every subprocess (SUITE_XLA_FLAGS), but ``make train`` runs with XLA's defaults,
which compile and round differently. Here one subprocess, with those flags taken out
again, trains a smoke run whole and the same run stopped after 2 of its 4 jitted calls
(Loop.stop_after_calls, as an interruption leaves it: checkpoints to call 2) then resumed
from its checkpoint; the two end with bitwise the same parameters and history. The
monitoring evaluation is replaced by a constant (a second large compile under these flags;
it reads the state, never writes it). The kills at every kind of point, under the suite's
flags: tests/test_faults.py.
"""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

from conftest import SUITE_XLA_FLAGS
from ballbeam_mjx import faults
from ballbeam_mjx.config import REPO_ROOT

SCRIPT = """
import dataclasses, sys
import flax.serialization, jax
from ballbeam_mjx import runlock, training
from ballbeam_mjx.config import EnvConfig, EvalConfig
from ballbeam_mjx.experiments import presets
cfg = dataclasses.replace(presets.TRAIN["smoke"], total_env_steps=512)  # 4 calls
assert cfg.num_calls == 4
# No monitoring evaluation (a second large compile under these flags): a constant reading.
training._monitor = lambda env, ctrl, mcfg, caps, key=None: (
    lambda ts: {k: [0.0] * caps.shape[0] for k in training.MONITOR_KEYS})
def run(d, **kw):
    with runlock.hold(sys.argv[1] + d):
        return training.train(EnvConfig(), cfg, [training.Variant()],
                              EvalConfig(episodes=2, duration_s=0.1),
                              loop=training.Loop(run_dir=sys.argv[1] + d, **kw))
whole = run("/whole")
assert run("/cut", stop_after_calls=2).stopped
cut = run("/cut", resume=True)
state = lambda r: flax.serialization.to_bytes(jax.device_get(r.params))
drop = lambda h: {k: v for k, v in h.items() if k not in ("wall_s", "train_call_s", "eval_call_s")}
print("params", "same" if state(whole) == state(cut) else "DIFFER")
print("history", "same" if drop(whole.history) == drop(cut.history) else "DIFFER")
"""


def user_env() -> dict:
    """This process's environment without the suite's XLA flags (a user's ``make train``)."""
    env = dict(os.environ, PYTHONPATH=str(REPO_ROOT))
    env["XLA_FLAGS"] = " ".join(f for f in env.get("XLA_FLAGS", "").split()
                                if f not in SUITE_XLA_FLAGS)
    env.pop(faults.ENV, None)
    return env


@pytest.mark.heavy
def test_resume_is_bitwise_under_the_users_xla_flags(tmp_path):
    env = user_env()
    assert not any(f in env["XLA_FLAGS"] for f in SUITE_XLA_FLAGS)
    proc = subprocess.run([sys.executable, "-c", SCRIPT, str(tmp_path)], cwd=REPO_ROOT,
                          env=env, capture_output=True, text=True, timeout=900)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert proc.stdout.split("\n")[-3:-1] == ["params same", "history same"], proc.stdout

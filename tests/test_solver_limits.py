"""The default solver iteration limits (1/1, substeps unrolled on an accelerator: the
setting `make solver-fidelity` chose) against MuJoCo's defaults 100/50: with one rope constraint Newton
converges in one iteration, so 10 s rollouts of the PID and of the
committed policy stay together and the metrics agree on a small evaluation set."""

from __future__ import annotations

import dataclasses
import json

import jax
import numpy as np

from ballbeam_mjx.config import EnvConfig, EvalConfig, PhysicsConfig
from ballbeam_mjx.env import (PHYSICS_STEPS, BallBeamEnv, physics_step, straight_line_linalg,
                               unrolled)
from ballbeam_mjx.evaluate import evaluate
from ballbeam_mjx.design import pid_search
from ballbeam_mjx.design.envs import pid_env
from ballbeam_mjx.policy import load_policy
from ballbeam_mjx.experiments.physics_setting import Setting
from ballbeam_mjx.results import POLICY_DIR, RESULTS_DIR

EVAL = EvalConfig(episodes=6, duration_s=10.0)
MUJOCO_DEFAULTS = {"solver_iterations": 100, "ls_iterations": 50}
# Trajectory tolerance: 0.5 mm on the ball, 1 mrad on the beam over 10 s (the success
# threshold is 10 mm; sensor noise x1 in Table IV is 1 mm and 5 mrad).
TOL_E, TOL_THETA = 5e-4, 1e-3


def _with_limits(env: BallBeamEnv, limits: dict) -> BallBeamEnv:
    return BallBeamEnv(dataclasses.replace(
        env.cfg, physics=dataclasses.replace(env.cfg.physics, **limits)))


def _compare(env: BallBeamEnv, ctrl, params, batch: bool):
    env_fast = env  # the defaults
    env_slow = _with_limits(env, MUJOCO_DEFAULTS)
    (m_fast, tr_fast), (m_slow, tr_slow) = (
        jax.device_get(evaluate(e, ctrl, params, EVAL, keep_traces=True, batch_params=batch))
        for e in (env_fast, env_slow))
    assert np.max(np.abs(tr_fast["e"] - tr_slow["e"])) < TOL_E
    assert np.max(np.abs(tr_fast["theta"] - tr_slow["theta"])) < TOL_THETA
    for key in ("SR", "FR"):
        np.testing.assert_array_equal(m_fast[key], m_slow[key])
    for key in ("CONT_s", "CLIT_s"):  # at most one 60 Hz step apart
        assert np.max(np.abs(m_fast[key] - m_slow[key])) <= 1.0 / 60 + 1e-6


def test_default_solver_limits_are_the_setting_the_fidelity_check_chose():
    """On an accelerator the default is the chosen setting; on the CPU the same limits with
    the loop kept (unrolling only saves GPU launches; the arithmetic is the same) and the
    library's Cholesky (slower there, and its rounding moves make train's row: PERF.md)."""
    doc = json.loads((RESULTS_DIR / "solver_fidelity.json").read_text())
    p = PhysicsConfig()
    assert p.unroll_substeps is None and p.small_linalg is None
    chosen = Setting(p.solver_iterations, p.ls_iterations, True,
                     straight_line_linalg(p, backend="gpu"))
    assert chosen.name == doc["chosen"]
    assert not straight_line_linalg(p, backend="cpu")
    assert unrolled(p) == (jax.default_backend() != "cpu")
    assert physics_step(p) is PHYSICS_STEPS[straight_line_linalg(p)]
    for value in (True, False):  # set explicitly, the same everywhere
        q = dataclasses.replace(p, unroll_substeps=value, small_linalg=value)
        assert unrolled(q) is value and physics_step(q) is PHYSICS_STEPS[value]
        assert straight_line_linalg(q, backend="cpu") is value


def test_pid_rollouts_agree_under_both_solver_limits():
    env = pid_env(EnvConfig())
    gains = pid_search.load_gains()[0.1]
    _compare(env, pid_search.CONTROLLER(env.cfg.task.dt), gains, batch=False)


def test_policy_rollouts_agree_under_both_solver_limits():
    env, ctrl, params, seeds, _ = load_policy(POLICY_DIR / "rl_full.msgpack")
    first = jax.tree_util.tree_map(lambda x: x[:1], params)
    _compare(env, ctrl, first, batch=True)

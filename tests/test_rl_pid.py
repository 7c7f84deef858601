"""The RL-PID head can move its gains where its law saturates: the PPO
loss on a batch the searched PID saturates in has a gradient with respect to the log gains,
which the old head (its mean atanh(clip(u)), the clip passing no gradient) did not."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from brax.training import types
from brax.training.acme import running_statistics, specs
from brax.training.agents.ppo import losses as ppo_losses

from ballbeam_mjx import rpo
from ballbeam_mjx.config import EnvConfig, TaskConfig
from ballbeam_mjx.env import BallBeamEnv
from ballbeam_mjx.experiments import presets

SEARCHED_03 = (590.0, 0.58, 0.79)  # about the committed search's winner at cap 0.3


def _old_pid_mean(u):
    """The head before this fix: the mean that makes the action a_max clip(u, +-1)."""
    return jnp.arctanh(jnp.clip(u, -rpo.LINEAR_EDGE, rpo.LINEAR_EDGE))


def _saturated_batch(env, nets, policy, normalizer, n=64, t=8, seed=0):
    """Transitions [n, t] whose PID output is past the clip (|u| > 1) at every step, the
    actions sampled from the head's own distribution (ratio 1), rewards random."""
    rng = np.random.default_rng(seed)
    e = rng.normal(0.0, 0.2, (n, t, 1))
    x = np.concatenate([e, rng.normal(0, 0.02, (n, t, 1)), rng.normal(0, 0.002, (n, t, 1))], -1)
    state = jnp.asarray(x, jnp.float32)
    priv = jnp.concatenate([state, jnp.zeros((n, t, 5), jnp.float32)], -1)
    obs = {"state": state, "privileged_state": priv}
    u = rpo.pid_increment(rpo.pid_gains(policy["pid"]["log_gains"]), state, env.cfg.task.dt)
    assert float(jnp.min(jnp.abs(u))) / env.cfg.task.a_max > 1.0  # saturated everywhere
    logits = nets.policy_network.apply(normalizer, policy, obs)
    dist = nets.parametric_action_distribution
    raw = dist.sample_no_postprocessing(logits, jax.random.PRNGKey(seed))
    return types.Transition(
        observation=obs, action=raw, reward=jnp.asarray(rng.normal(0, 1, (n, t)), jnp.float32),
        discount=jnp.ones((n, t), jnp.float32), next_observation=obs,
        extras={"policy_extras": {"log_prob": dist.log_prob(logits, raw), "raw_action": raw,
                                  "distribution_params": logits},
                "state_extras": {"truncation": jnp.zeros((n, t), jnp.float32)}})


def _log_gain_gradient(monkeypatch=None):
    env = BallBeamEnv(EnvConfig(task=TaskConfig(obs="pid", v_max=0.3)))
    cfg = dataclasses.replace(presets.TRAIN["smoke"], actors=("mlp", "pid"))
    nets = rpo.make_networks(env, cfg)
    k_pol, k_val = jax.random.split(jax.random.PRNGKey(0))
    policy = nets.policy_network.init(k_pol)
    policy = dict(policy, use_pid=jnp.float32(1.0),
                  pid=dict(policy["pid"], log_gains=jnp.log(jnp.asarray(SEARCHED_03)) / rpo.PID_LOG_SCALE))
    normalizer = running_statistics.init_state(
        {"state": specs.Array((3,), jnp.dtype("float32")),
         "privileged_state": specs.Array((8,), jnp.dtype("float32"))})
    params = ppo_losses.PPONetworkParams(policy=policy, value=nets.value_network.init(k_val))
    data = _saturated_batch(env, nets, policy, normalizer)
    loss = lambda p: rpo.rpo_loss(p, normalizer, data, jax.random.PRNGKey(1), nets, cfg)[0]
    return np.asarray(jax.grad(loss)(params).policy["pid"]["log_gains"])


def test_saturated_batch_has_a_log_gain_gradient(monkeypatch):
    grad = _log_gain_gradient()
    assert np.all(np.isfinite(grad)) and np.abs(grad).max() > 1e-4, grad
    # The same batch through the old clipped mean: no gradient at all (the defect).
    monkeypatch.setattr(rpo, "pid_mean", _old_pid_mean)
    np.testing.assert_array_equal(_log_gain_gradient(), np.zeros(3))

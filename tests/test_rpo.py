"""The RPO trainer: loss equivalence with Brax's PPO, a learning signal, vmapped seeds,
and the committed policy going through the shared evaluation."""

from __future__ import annotations

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.training.agents.ppo import losses as ppo_losses

from ballbeam_mjx import rpo
from ballbeam_mjx.experiments import presets
from ballbeam_mjx.policy import load_policy
from ballbeam_mjx.config import EnvConfig, EvalConfig, TaskConfig
from ballbeam_mjx.env import BallBeamEnv
from ballbeam_mjx.evaluate import evaluate, summarize

SMOKE = presets.TRAIN["smoke"]


@pytest.fixture(scope="module")
def rl_env():
    return BallBeamEnv(EnvConfig(task=TaskConfig(v_max=0.5)))


@pytest.fixture(scope="module")
def batch(rl_env):
    """One unroll of the untrained policy, as the loss sees it ([envs, T])."""
    t = rpo.make_trainer(rl_env, SMOKE)
    ts = jax.jit(t.init)(jax.random.PRNGKey(0))
    ts, _ = jax.jit(t.iterate)(ts)  # normaliser has statistics

    # Re-collect with the trainer's own unroll by running one more iteration's collection:
    # the simplest faithful batch is a Transition built from real env steps.
    from brax.training import types
    nets = t.nets
    dist = nets.parametric_action_distribution
    v_step = jax.vmap(rl_env.step)

    def unroll(state, key):
        def body(s, k):
            obs = rpo.observation(s)
            logits = nets.policy_network.apply(ts.normalizer, ts.params.policy, obs)
            raw = dist.sample_no_postprocessing(logits, k)
            nxt = v_step(s, rl_env.cfg.task.a_max * dist.postprocess(raw)[:, 0])
            tr = types.Transition(
                observation=obs, action=raw, reward=nxt.reward,
                discount=1.0 - nxt.done.astype(jnp.float32),
                next_observation=rpo.observation(nxt),
                extras={"policy_extras": {"log_prob": dist.log_prob(logits, raw), "raw_action": raw,
                                          "distribution_params": logits},
                        "state_extras": {"truncation": jnp.zeros(nxt.done.shape, jnp.float32)}})
            return nxt, tr
        return jax.lax.scan(body, state, jax.random.split(key, 8))[1]

    data = jax.jit(unroll)(ts.env_state, jax.random.PRNGKey(1))
    data = jax.tree_util.tree_map(lambda x: jnp.swapaxes(x, 0, 1), data)
    return t, ts, data


def test_rpo_alpha_zero_is_exactly_brax_ppo(batch):
    t, ts, data = batch
    cfg = dataclasses.replace(SMOKE, rpo_alpha=0.0)
    key = jax.random.PRNGKey(3)
    ours, m_ours = rpo.rpo_loss(ts.params, ts.normalizer, data, key, t.nets, cfg)
    ppo, m_ppo = ppo_losses.compute_ppo_loss(
        ts.params, ts.normalizer, data, key, t.nets, entropy_cost=cfg.entropy_cost,
        discounting=cfg.discounting, reward_scaling=cfg.reward_scaling,
        gae_lambda=cfg.gae_lambda, clipping_epsilon=cfg.clipping_epsilon,
        normalize_advantage=True, vf_coefficient=cfg.vf_coefficient)
    assert float(ours) == float(ppo)
    for k in ("policy_loss", "v_loss", "entropy_loss"):
        assert float(m_ours[k]) == float(m_ppo[k])


def test_rpo_alpha_perturbs_update_logprob_not_rollout_actions(batch):
    t, ts, data = batch
    key = jax.random.PRNGKey(4)
    obs = jax.tree_util.tree_map(lambda x: x[:, 0], data.observation)
    raw = data.extras["policy_extras"]["raw_action"][:, 0]
    dist = t.nets.parametric_action_distribution
    plain = dist.log_prob(t.nets.policy_network.apply(ts.normalizer, ts.params.policy, obs), raw)
    pert_net = rpo.rpo_network(t.nets, 0.5, key)
    pert = dist.log_prob(pert_net.policy_network.apply(ts.normalizer, ts.params.policy, obs), raw)
    assert float(jnp.max(jnp.abs(pert - plain))) > 1e-3  # the update's log-prob moves
    zero = rpo.rpo_network(t.nets, 0.0, key)
    np.testing.assert_array_equal(
        zero.policy_network.apply(ts.normalizer, ts.params.policy, obs),
        t.nets.policy_network.apply(ts.normalizer, ts.params.policy, obs))
    # The rollout policy is the trainer's unperturbed network: alpha changes nothing there.
    t_big = rpo.make_trainer(BallBeamEnv(EnvConfig(task=TaskConfig(v_max=0.5))),
                             dataclasses.replace(SMOKE, rpo_alpha=2.0))
    a1 = t.nets.policy_network.apply(ts.normalizer, ts.params.policy, obs)
    a2 = t_big.nets.policy_network.apply(ts.normalizer, ts.params.policy, obs)
    np.testing.assert_array_equal(a1, a2)


@pytest.mark.heavy
def test_short_training_improves_reward():
    """A learning signal on 2 CPU cores in under a minute (26 iterations): the mean reward
    per step of the last iterations clearly beats the untrained policy's (which drops the
    ball). At the task's default cap (0.1), where it comes sooner than at the RL cap."""
    cfg = dataclasses.replace(presets.TRAIN["cpu"], num_envs=128, unroll_length=32,
                              total_env_steps=110_000, iterations_per_call=1,
                              learning_rate_end=None)
    env = BallBeamEnv(EnvConfig())
    _, m = jax.jit(lambda k: rpo.train(env, cfg, k))(jax.random.PRNGKey(0))
    r = np.asarray(m["reward_per_step"])
    fail = np.asarray(m["failure_rate"])
    before, after = r[:3].mean(), r[-5:].mean()
    assert after > before + 0.3, (before, after)
    assert fail[-5:].mean() < 0.5 * fail[:3].mean(), (fail[:3], fail[-5:])


@pytest.mark.heavy
def test_committed_policy_reproduces_the_table1_row():
    """`make eval` path: the committed 5-seed policy loads and balances every seed's
    episodes (Table I: SR 100% on all 1000), at the row's cap."""
    from ballbeam_mjx.results import POLICY_DIR, RESULTS_DIR

    env, ctrl, params, seeds, meta = load_policy(POLICY_DIR / "rl_full.msgpack")
    row = next(r for r in json.loads((RESULTS_DIR / "table1.json").read_text())["rows"]
               if r.get("policy", "").endswith("rl_full.msgpack"))
    assert seeds == row["seeds"] and env.cfg.task.v_max == row["v_max"]
    per_ep, _ = evaluate(env, ctrl, params, EvalConfig(episodes=16), batch_params=True)
    for i in range(len(seeds)):
        s = summarize({k: v[i] for k, v in per_ep.items()})
        assert s["SR"] == 100.0 and s["SE_mm"] < 5.0, (seeds[i], s)


# ---- the linear actor (H1 vs H2) -------------------------------------------------------------
def _linear_params(nets, env, gains, mu, sigma):
    """Policy params whose linear head is the incremental PID with ``gains`` (raw inputs)."""
    from brax.training.acme import running_statistics
    kp, ti, td = gains
    dt, a_max = env.cfg.task.dt, env.cfg.task.a_max
    c = np.array([kp * dt / ti, kp, kp * td / dt])  # on [e, e', e'']
    w = c * sigma / a_max
    policy = nets.policy_network.init(jax.random.PRNGKey(0))
    policy = dict(policy, use_linear=jnp.float32(1.0),
                  linear=dict(policy["linear"], w=jnp.asarray(w[:, None], jnp.float32),
                              b=jnp.asarray([np.sum(w * mu / sigma)], jnp.float32)))
    norm = running_statistics.init_state(
        {"state": jnp.zeros(3), "privileged_state": jnp.zeros(8)})
    norm = norm.replace(mean=dict(norm.mean, state=jnp.asarray(mu, jnp.float32)),
                        std=dict(norm.std, state=jnp.asarray(sigma, jnp.float32)))
    return norm, policy


def test_linear_actor_is_the_clipped_incremental_pid():
    from ballbeam_mjx.control import pid
    env = BallBeamEnv(EnvConfig(task=TaskConfig(obs="pid")))
    cfg = dataclasses.replace(SMOKE, actors=("mlp", "linear"))
    nets = rpo.make_networks(env, cfg)
    gains, mu, sigma = (8.0, 1.5, 0.4), np.array([0.01, 0.001, 0.0]), np.array([0.2, 0.01, 0.002])
    norm, policy = _linear_params(nets, env, gains, mu, sigma)
    ctrl = rpo.make_policy_controller(env, nets)
    rng = np.random.default_rng(0)
    g = pid.PIDGains.make(*gains)
    for scale in (1e-3, 1.0):  # inside the linear range, and mostly saturated
        for _ in range(8):
            e, e1, e2 = rng.normal(0, scale, 3)
            full = jnp.asarray([e, e - e1, e - 2 * e1 + e2, 0, 0, 0, 0, 0], jnp.float32)
            params = (norm, policy, jnp.ones(8))
            a, _ = ctrl.act(params, ctrl.init(params, full), full)
            want, _ = pid.increment(g, e, pid.PIDHistory(e1=e1, e2=e2), env.cfg.task.dt)
            want = np.clip(float(want), -env.cfg.task.a_max, env.cfg.task.a_max)
            assert abs(float(a) - want) <= 1e-4 * env.cfg.task.a_max + 1e-5 * abs(want), (scale, a, want)
    learned = rpo.learned_pid((norm, policy, jnp.ones(8)), env.cfg.task.dt, env.cfg.task.a_max)
    np.testing.assert_allclose([learned["kp"], learned["ti"], learned["td"]], gains, rtol=1e-5)
    assert abs(learned["bias"]) < 1e-9  # the bias that makes the head the PID law exactly


def test_pid_actor_starts_at_its_gains_and_is_the_tanh_saturated_incremental_pid():
    """RL-PID: the trainer's init puts the start gains into the head (and the flag on for
    it alone); its deterministic action is the PID law saturated by the distribution's
    tanh, a_max tanh(u / a_max) (rpo.pid_mean), on the raw inputs, and its gains are what
    learned_gains reads back."""
    from ballbeam_mjx.control import pid
    env = BallBeamEnv(EnvConfig(task=TaskConfig(obs="pid")))
    cfg = dataclasses.replace(SMOKE, actors=("mlp", "linear", "pid"))
    t = rpo.make_trainer(env, cfg)
    gains = (40.0, 1.4, 0.46)
    keys = jnp.stack([jax.random.PRNGKey(0)] * 3)
    starts = jnp.log(jnp.asarray([gains] * 3, jnp.float32))
    ts = jax.jit(jax.vmap(t.init))(keys, jnp.full(3, 0.1), jnp.ones((3, 8)),
                                   jnp.asarray([0, 1, 2]), None, starts)
    policy = ts.params.policy
    np.testing.assert_array_equal(policy["use_linear"], [0.0, 1.0, 0.0])
    np.testing.assert_array_equal(policy["use_pid"], [0.0, 0.0, 1.0])
    one = jax.tree_util.tree_map(lambda x: x[2], rpo.policy_params(ts))
    got = rpo.learned_gains(one, "pid", env.cfg.task.dt, env.cfg.task.a_max)
    np.testing.assert_allclose([got["kp"], got["ti"], got["td"]], gains, rtol=1e-5)
    ctrl = rpo.make_policy_controller(env, t.nets)
    rng = np.random.default_rng(1)
    g = pid.PIDGains.make(*gains)
    for scale in (1e-4, 1e-2):  # inside the linear range, and mostly saturated
        for _ in range(8):
            e, e1, e2 = rng.normal(0, scale, 3)
            full = jnp.asarray([e, e - e1, e - 2 * e1 + e2, 0, 0, 0, 0, 0], jnp.float32)
            a, _ = ctrl.act(one, ctrl.init(one, full), full)
            want, _ = pid.increment(g, e, pid.PIDHistory(e1=e1, e2=e2), env.cfg.task.dt)
            want = env.cfg.task.a_max * np.tanh(float(want) / env.cfg.task.a_max)
            assert abs(float(a) - want) <= 1e-5 * env.cfg.task.a_max, (scale, a, want)


@pytest.mark.heavy
def test_mlp_linear_and_pid_runs_share_a_program_and_keep_their_heads(rl_env):
    """Three runs of one program, flags mlp, linear, pid: one iteration of training moves
    each run's own head only, and the pid run's log gains (from the searched gains of cap
    0.3, where that PID saturates in most steps) by more than rounding."""
    env = BallBeamEnv(EnvConfig(task=TaskConfig(obs="pid")))
    cfg = dataclasses.replace(SMOKE, actors=("mlp", "linear", "pid"))
    t = rpo.make_trainer(env, cfg)
    keys = jnp.stack([jax.random.PRNGKey(0)] * 3)
    starts = jnp.log(jnp.asarray([[590.0, 0.58, 0.79]] * 3, jnp.float32))
    ts0 = jax.jit(jax.vmap(t.init))(keys, jnp.full(3, 0.3), jnp.ones((3, 8)),
                                    jnp.asarray([0, 1, 2]), None, starts)
    ts1, _ = jax.jit(jax.vmap(t.iterate))(ts0)
    # No weak-typed leaf: a checkpoint restores strong types, and a resumed run would
    # otherwise compile the training program again.
    assert not any(jax.typeof(x).weak_type for x in jax.tree_util.tree_leaves(ts0))
    p0, p1 = ts0.params.policy, ts1.params.policy
    np.testing.assert_array_equal(p1["use_linear"], [0.0, 1.0, 0.0])  # never trained
    np.testing.assert_array_equal(p1["use_pid"], [0.0, 0.0, 1.0])
    same = lambda a, b, i: all(np.array_equal(np.asarray(x)[i], np.asarray(y)[i]) for x, y in
                               zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)))
    for i, head in enumerate(("mlp", "linear", "pid")):
        for j, other in enumerate(("mlp", "linear", "pid")):
            assert same(p0[other], p1[other], i) == (i != j), (head, other)
    moved = np.abs(np.asarray(p1["pid"]["log_gains"][2] - p0["pid"]["log_gains"][2]))
    assert moved.max() > 1e-5, moved  # Adam's first steps: about the learning rate each


def test_learning_rate_decays_linearly_to_its_end():
    """train.learning_rate_end: Adam's step (lr x a unit ratio at a constant gradient)
    falls linearly to the end value by the budget's last gradient step; the default is
    constant."""
    cfg = rpo.TrainConfig(num_envs=16, unroll_length=4, num_minibatches=2, num_epochs=1,
                          total_env_steps=128, iterations_per_call=1, learning_rate_end=0.0)
    n = cfg.num_iterations * cfg.num_epochs * cfg.num_minibatches
    for c, want in ((cfg, [cfg.learning_rate * (1 - i / n) for i in range(n + 1)]),
                    (dataclasses.replace(cfg, learning_rate_end=None), [cfg.learning_rate] * (n + 1))):
        opt, params = rpo.make_optimizer(c), jnp.ones(3)
        state, steps = opt.init(params), []
        for _ in range(n + 1):
            update, state = opt.update(jnp.full(3, 0.1), state, params)
            steps.append(float(jnp.abs(update).max()))
        np.testing.assert_allclose(steps, want, rtol=1e-3, atol=1e-9)

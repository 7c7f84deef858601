"""The RPO trainer: loss equivalence with Brax's PPO, a learning signal, vmapped seeds,
and the committed policy going through the shared evaluation."""

from __future__ import annotations

import dataclasses
import json

import jax
import jax.numpy as jnp
import numpy as np
import pytest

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
def first_iteration(rl_env):
    """The smoke trainer, its state after one training iteration and that iteration's metrics."""
    t = rpo.make_trainer(rl_env, SMOKE)
    ts = jax.jit(t.init)(jax.random.PRNGKey(0))
    ts, metrics = jax.jit(t.iterate)(ts)
    return t, ts, metrics


@pytest.fixture(scope="module")
def batch(rl_env, first_iteration):
    """One unroll of the untrained policy, as the loss sees it ([envs, T])."""
    t, ts, _ = first_iteration  # normaliser has statistics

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


def _softplus(x):
    return np.logaddexp(0.0, x)


def _hand_log_prob(logits, raw, cfg):
    """Tanh-normal log-density of the pre-tanh action, in float64 numpy: std softplus(raw
    std) + 0.001 times var_scale = init_noise_std / ln 2 (rpo.make_factory's distribution)."""
    loc, s = np.split(np.asarray(logits, np.float64), 2, axis=-1)
    scale = (_softplus(s) + 0.001) * (cfg.init_noise_std / np.log(2.0))
    x = np.asarray(raw, np.float64)
    normal = -0.5 * ((x - loc) / scale) ** 2 - np.log(scale) - 0.5 * np.log(2 * np.pi)
    tanh_jacobian = 2.0 * (np.log(2.0) - x - _softplus(-2.0 * x))
    return (normal - tanh_jacobian).sum(-1)


def _hand_ppo(logits, values, bootstrap, data, cfg):
    """PPO's clipped surrogate and value loss, from the policy's logits and the critic's
    values ([envs, T]), written out from the PPO paper and GAE (float64 numpy, not Brax)."""
    f = lambda x: np.asarray(x, np.float64)  # noqa: E731
    r = f(data.reward) * cfg.reward_scaling
    trunc = f(data.extras["state_extras"]["truncation"])
    term, live = (1 - f(data.discount)) * (1 - trunc), 1 - trunc
    v, g, lam = f(values), cfg.discounting, cfg.gae_lambda
    v_next = np.concatenate([v[:, 1:], f(bootstrap)[:, None]], axis=1)
    delta = (r + g * (1 - term) * v_next - v) * live
    acc, vs_minus_v = np.zeros(v.shape[0]), np.zeros_like(v)
    for t in reversed(range(v.shape[1])):
        acc = delta[:, t] + g * (1 - term[:, t]) * live[:, t] * lam * acc
        vs_minus_v[:, t] = acc
    vs = vs_minus_v + v
    vs_next = np.concatenate([vs[:, 1:], f(bootstrap)[:, None]], axis=1)
    adv = (r + g * (1 - term) * vs_next - v) * live
    adv = (adv - adv.mean()) / (adv.std() + 1e-8)
    raw = data.extras["policy_extras"]["raw_action"]
    rho = np.exp(_hand_log_prob(logits, raw, cfg) - f(data.extras["policy_extras"]["log_prob"]))
    eps = cfg.clipping_epsilon
    policy_loss = -np.mean(np.minimum(rho * adv, np.clip(rho, 1 - eps, 1 + eps) * adv))
    return policy_loss, 0.5 * cfg.vf_coefficient * np.mean((vs - v) ** 2), vs


def _off_policy(data, key):
    """The batch with its behaviour log-probs moved by up to +-0.6, so that the ratios
    spread past PPO's clip range on both sides (on-policy they are all 1)."""
    pe = data.extras["policy_extras"]
    shift = jax.random.uniform(key, pe["log_prob"].shape, minval=-0.6, maxval=0.6)
    extras = {**data.extras, "policy_extras": {**pe, "log_prob": pe["log_prob"] + shift}}
    return data._replace(extras=extras)


def _critic(t, ts, data):
    value = lambda o: t.nets.value_network.apply(ts.normalizer, ts.params.value, o)  # noqa: E731
    return value(data.observation), value(jax.tree_util.tree_map(lambda x: x[:, -1],
                                                                  data.next_observation))


@pytest.mark.parametrize("alpha", [0.0, 0.5])
def test_rpo_loss_is_the_hand_written_ppo_loss_on_its_perturbed_policy(batch, alpha,
                                                                         monkeypatch):
    """At alpha 0 on the plain policy's logits (exactly Brax's PPO); at alpha > 0 on the
    logits of the network rpo_loss perturbed with the config's alpha (whose perturbation
    the next test checks). The ratios are spread past the clip range."""
    t, ts, data = batch
    cfg = dataclasses.replace(SMOKE, rpo_alpha=alpha)
    data = _off_policy(data, jax.random.PRNGKey(5))
    used, make = [], rpo.rpo_network
    monkeypatch.setattr(rpo, "rpo_network", lambda n, a, k: used.append((a, make(n, a, k)))
                        or used[-1][1])
    loss, m = rpo.rpo_loss(ts.params, ts.normalizer, data, jax.random.PRNGKey(3), t.nets, cfg)
    assert [a for a, _ in used] == [alpha]
    nets = t.nets if alpha == 0 else used[0][1]
    time_major = jax.tree_util.tree_map(lambda x: jnp.swapaxes(x, 0, 1), data.observation)
    logits = jnp.swapaxes(nets.policy_network.apply(ts.normalizer, ts.params.policy,
                                                    time_major), 0, 1)  # as the loss draws z
    values, bootstrap = _critic(t, ts, data)
    policy_loss, v_loss, returns = _hand_ppo(logits, values, bootstrap, data, cfg)
    log_rho = (_hand_log_prob(logits, data.extras["policy_extras"]["raw_action"], cfg)
               - np.asarray(data.extras["policy_extras"]["log_prob"], np.float64))
    rho, eps = np.exp(log_rho), cfg.clipping_epsilon
    assert (rho < 1 - eps).any() and (rho > 1 + eps).any()  # both sides of the clip
    assert float(m["policy_loss"]) == pytest.approx(policy_loss, rel=1e-4, abs=1e-6)
    assert float(m["v_loss"]) == pytest.approx(v_loss, rel=1e-4)
    # The PPO diagnostics, written out as CleanRL computes them
    assert float(m["approx_kl"]) == pytest.approx(np.mean(rho - 1 - log_rho), rel=1e-3, abs=1e-6)
    assert float(m["clip_fraction"]) == pytest.approx(np.mean(np.abs(rho - 1) > eps), abs=0.02)
    ev = 1 - np.var(returns - np.asarray(values, np.float64)) / np.var(returns)
    assert float(m["explained_variance"]) == pytest.approx(ev, rel=1e-3, abs=1e-4)
    assert float(loss) == pytest.approx(float(m["policy_loss"] + m["v_loss"] + m["entropy_loss"]),
                                        rel=1e-6)


def test_the_ppo_diagnostics_are_in_a_training_iterations_metrics(first_iteration):
    """Approximate KL, clip fraction and explained variance come out of one smoke training
    iteration, finite and in their ranges (KL >= 0, a share in [0, 1], EV <= 1)."""
    _, _, metrics = first_iteration
    got = {k: float(metrics[k]) for k in rpo.DIAGNOSTICS}
    assert all(np.isfinite(v) for v in got.values()), got
    assert got["approx_kl"] >= 0 and 0 <= got["clip_fraction"] <= 1
    assert got["explained_variance"] <= 1


def test_explained_variance_is_one_for_the_returns_and_zero_for_a_constant():
    returns = jnp.asarray(np.random.default_rng(0).normal(1.0, 2.0, (16, 8)), jnp.float32)
    assert float(rpo.explained_variance(returns, returns)) == 1.0
    constant = jnp.full_like(returns, 3.7)
    assert float(rpo.explained_variance(constant, returns)) == pytest.approx(0.0, abs=1e-6)
    noisy = returns + 0.5 * jnp.asarray(np.random.default_rng(1).normal(size=(16, 8)), jnp.float32)
    assert 0 < float(rpo.explained_variance(noisy, returns)) < 1
    on_policy = rpo.ppo_diagnostics(jnp.zeros((16, 8)), returns, returns, 0.2)
    assert float(on_policy["approx_kl"]) == 0.0 and float(on_policy["clip_fraction"]) == 0.0


def test_the_hand_log_prob_is_the_rollouts(batch):
    """The tests' tanh-normal density is the one the rollout recorded (so the hand PPO
    loss above reads the same distribution the trainer samples)."""
    t, ts, data = batch
    logits = t.nets.policy_network.apply(ts.normalizer, ts.params.policy, data.observation)
    np.testing.assert_allclose(
        _hand_log_prob(logits, data.extras["policy_extras"]["raw_action"], SMOKE),
        np.asarray(data.extras["policy_extras"]["log_prob"]), rtol=1e-3, atol=3e-3)  # float32


def test_rpo_perturbation_is_uniform_over_plus_minus_alpha(batch):
    """z = perturbed mean - mean: zero at alpha 0 for any key; at alpha > 0 within
    [-alpha, alpha], reaching both ends, one draw per row, and uniform (Kolmogorov-Smirnov
    on 4096 rows); the std half of the logits untouched; another key, other draws."""
    from scipy import stats
    t, ts, data = batch
    rows = jax.tree_util.tree_map(lambda x: jnp.tile(x.reshape(-1, x.shape[-1]), (32, 1)),
                                  data.observation)
    apply = lambda nets: nets.policy_network.apply(ts.normalizer, ts.params.policy, rows)  # noqa: E731
    plain = np.asarray(apply(t.nets))
    for k in range(3):
        np.testing.assert_array_equal(apply(rpo.rpo_network(t.nets, 0.0, jax.random.PRNGKey(k))),
                                      plain)
    alpha = 0.5
    pert = np.asarray(apply(rpo.rpo_network(t.nets, alpha, jax.random.PRNGKey(4))))
    np.testing.assert_array_equal(pert[:, 1], plain[:, 1])
    z = (pert[:, 0].astype(np.float64) - plain[:, 0])
    assert z.shape == (4096,) and np.abs(z).max() <= alpha + 1e-5
    assert z.min() < -0.99 * alpha and z.max() > 0.99 * alpha
    assert stats.kstest(z, stats.uniform(-alpha, 2 * alpha).cdf).pvalue > 1e-3
    assert abs(z.mean()) < 4 * alpha / np.sqrt(3 * len(z))
    other = np.asarray(apply(rpo.rpo_network(t.nets, alpha, jax.random.PRNGKey(5))))
    assert not np.allclose(other[:, 0], pert[:, 0])


def test_the_critic_reads_the_privileged_vector_the_actor_its_own(batch):
    """The asymmetric actor-critic: the value network's output moves with the privileged
    vector and not with the actor's input; the policy's the other way round."""
    t, ts, data = batch
    obs = jax.tree_util.tree_map(lambda x: x[:, 0], data.observation)
    other = jax.tree_util.tree_map(lambda x: x[::-1] + 0.5, obs)  # other envs' vectors, moved
    value = lambda o: np.asarray(t.nets.value_network.apply(ts.normalizer, ts.params.value, o))  # noqa: E731
    policy = lambda o: np.asarray(t.nets.policy_network.apply(ts.normalizer, ts.params.policy, o))  # noqa: E731
    actor_moved = {**obs, "state": other["state"]}
    critic_moved = {**obs, "privileged_state": other["privileged_state"]}
    np.testing.assert_array_equal(value(actor_moved), value(obs))
    assert np.abs(value(critic_moved) - value(obs)).max() > 1e-4
    np.testing.assert_array_equal(policy(critic_moved), policy(obs))
    assert np.abs(policy(actor_moved) - policy(obs)).max() > 1e-4


@pytest.mark.heavy
def test_short_training_improves_reward():
    """A learning signal on 2 CPU cores in under a minute (26 iterations): the mean reward
    per step of the last iterations clearly beats the untrained policy's (which drops the
    ball). At the task's default cap (0.1), where it comes sooner than at the RL cap."""
    cfg = dataclasses.replace(presets.CPU_16_EPOCHS, num_envs=128, unroll_length=32,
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


def test_the_pid_law_is_written_once_for_the_pid_controller_and_the_rl_pid_head(monkeypatch):
    """control/pid.py's ``law`` is the one expression of the incremental PID: perturbing it
    moves the PID controller's action and RL-PID's head mean alike (no env, no compile:
    both paths called on hand-made arrays)."""
    from brax.training import networks as brax_networks
    from ballbeam_mjx.control import pid
    dt, a_max, gains = 1.0 / 60.0, 0.05, (40.0, 1.4, 0.46)
    mlp = brax_networks.FeedForwardNetwork(init=lambda key: {},
                                           apply=lambda n, p, obs: jnp.zeros((2,)))
    heads = rpo.with_actor_heads(mlp, ("mlp", "pid"), 3, dt, a_max)
    params = heads.init(jax.random.PRNGKey(0))
    params.update(use_pid=jnp.float32(1.0), pid=dict(
        params["pid"], log_gains=jnp.log(jnp.asarray(gains, jnp.float32)) / rpo.PID_LOG_SCALE))
    e, e1, e2 = 0.02, 0.015, 0.012
    full = jnp.asarray([e, e - e1, e - 2 * e1 + e2, 0, 0, 0, 0, 0], jnp.float32)
    ctrl = pid.make_controller(dt)
    g = pid.PIDGains.make(*gains)

    def both():
        a, _ = ctrl.act(g, pid.PIDHistory(e1=jnp.float32(e1), e2=jnp.float32(e2)), full)
        mean = heads.apply(None, params, {"state": full[:3]})[0]
        return float(a), float(mean)

    a, mean = both()
    assert mean == pytest.approx(a / a_max, rel=1e-5)  # the head's mean is the law over a_max
    plain = pid.law
    monkeypatch.setattr(pid, "law", lambda g, e, de, dde, dt: plain(g, e, de, dde, dt) + 0.01)
    a2, mean2 = both()
    assert a2 == pytest.approx(a + 0.01, abs=1e-6)
    assert mean2 == pytest.approx((a + 0.01) / a_max, rel=1e-5)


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

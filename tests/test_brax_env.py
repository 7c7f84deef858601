"""The Brax adapter: its step is BallBeamEnv.step, Brax's training wrappers reset the
controller memory with the physics, and stock ``brax...ppo.train`` trains on it."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.wrappers import training as brax_wrappers

from ballbeam_mjx.experiments import brax_ppo, presets
from ballbeam_mjx.brax_env import REWARD_TERMS, BraxBallBeam
from ballbeam_mjx.config import ConfigError, EnvConfig, TaskConfig

EPISODE = 3  # truncation after 3 steps in the wrapper test


@pytest.fixture(scope="module")
def benv():
    return BraxBallBeam(EnvConfig(task=TaskConfig(v_max=0.5)))


def test_interface(benv):
    assert benv.action_size == 1
    assert benv.backend == "mjx"
    assert benv.observation_size == {"state": (8,), "privileged_state": (8,)}
    s = benv.reset(jax.random.PRNGKey(0))
    ref = benv.env.reset(jax.random.PRNGKey(0))
    np.testing.assert_array_equal(s.obs["state"], ref.obs)
    np.testing.assert_array_equal(s.obs["privileged_state"], ref.full_obs)
    assert set(s.metrics) == set(REWARD_TERMS)
    assert set(s.info["controller"]) == {"v_cmd", "a_prev", "e1", "e2", "geo"}
    assert s.done.dtype == jnp.float32


def test_wrapped_step_is_ballbeam_step_and_autoreset_resets_memory(benv):
    """Through VmapWrapper/EpisodeWrapper/AutoResetWrapper (brax's ``wrap``): while the
    episode runs, obs, reward and done are BallBeamEnv.step's on the same state with
    a = a_max * action; at truncation (which the env never sees) the velocity command and
    the SE(3) controller's state return to the episode's first ones with the physics."""
    env = benv.env
    w = brax_wrappers.wrap(benv, episode_length=EPISODE)
    a_max = jnp.float32(env.cfg.task.a_max)

    @jax.jit
    def both(ws, action):
        return w.step(ws, action), jax.vmap(env.step)(ws.pipeline_state, a_max * action[:, 0])

    ws = w.reset(jax.random.split(jax.random.PRNGKey(1), 2))
    first = ws.pipeline_state
    actions = [[1.0, -0.5], [0.25, 2.0], [1.0, 1.0], [-1.0, 0.5]]  # 2.0: clipped to a_max
    for k, a in enumerate(actions, start=1):
        nxt, ref = both(ws, jnp.asarray(a, jnp.float32)[:, None])
        np.testing.assert_array_equal(nxt.reward, ref.reward)
        terms = sum(nxt.metrics[t] for t in REWARD_TERMS)
        np.testing.assert_allclose(terms, ref.reward, rtol=1e-6, atol=1e-6)
        np.testing.assert_array_equal(nxt.info["controller"]["v_cmd"], ref.v_cmd)
        np.testing.assert_array_equal(ref.a_prev, np.clip(a_max * np.float32(a), -a_max, a_max))
        if k % EPISODE:  # running: the adapter's state is BallBeamEnv's
            np.testing.assert_array_equal(nxt.obs["state"], ref.obs)
            np.testing.assert_array_equal(nxt.obs["privileged_state"], ref.full_obs)
            np.testing.assert_array_equal(nxt.done, ref.done.astype(np.float32))
            np.testing.assert_array_equal(nxt.pipeline_state.v_cmd, ref.v_cmd)
            assert np.all(np.asarray(nxt.pipeline_state.t) == k % EPISODE)
        else:  # truncated and auto-reset: back to the first state, memory included
            np.testing.assert_array_equal(nxt.done, np.ones(2, np.float32))
            np.testing.assert_array_equal(nxt.info["truncation"], np.ones(2, np.float32))
            assert np.all(np.abs(np.asarray(ref.v_cmd)) > 0)  # what would have leaked
            for got, want in ((nxt.pipeline_state.v_cmd, first.v_cmd),
                              (nxt.pipeline_state.e1, first.e1),
                              (nxt.pipeline_state.geo.int_vz, first.geo.int_vz),
                              (nxt.pipeline_state.geo.rotor_speed, first.geo.rotor_speed),
                              (nxt.pipeline_state.t, first.t),
                              (nxt.obs["privileged_state"], first.full_obs)):
                np.testing.assert_array_equal(got, want)
        ws = nxt


def _finite(tree):
    return all(np.all(np.isfinite(np.asarray(x))) for x in jax.tree_util.tree_leaves(tree))


def test_device_put_replicated_replacement_is_jaxs_own(monkeypatch):
    """The adapter's replacement gives what jax's own gave (a stacked copy per device), and
    is installed only where jax lacks the name (as jax >= 0.10 does)."""
    import warnings
    from ballbeam_mjx import brax_env
    tree = {"w": jnp.arange(6.0).reshape(2, 3), "k": jnp.asarray(7, jnp.int32)}
    devices = jax.local_devices()
    ours = brax_env.device_put_replicated(tree, devices)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        theirs = jax.device_put_replicated(tree, devices)
    for a, b in zip(jax.tree_util.tree_leaves(ours), jax.tree_util.tree_leaves(theirs)):
        assert a.shape == b.shape and a.dtype == b.dtype and set(a.devices()) == set(b.devices())
        np.testing.assert_array_equal(a, b)
    assert brax_env.ensure_device_put_replicated() is False  # this jax still has its own
    _without_device_put_replicated(monkeypatch)
    try:
        assert brax_env.ensure_device_put_replicated() is True
        assert jax.device_put_replicated is brax_env.device_put_replicated
    finally:
        jax.__dict__.pop("device_put_replicated", None)


def _without_device_put_replicated(monkeypatch):
    """jax as of 0.10: the name raises AttributeError."""
    known = jax.__getattr__

    def gone(name):
        if name == "device_put_replicated":
            raise AttributeError("jax.device_put_replicated was removed")
        return known(name)

    monkeypatch.setattr(jax, "__getattr__", gone)


def _numpy_action(params, state, a_max):
    """The deterministic action written out in numpy from ppo.train's (normalizer, policy,
    value): the actor's input normalised by its running mean and std, Brax's MLP (swish
    between Dense layers), a_max * tanh of the mean (the first half of its output)."""
    norm, policy = params[0], params[1]["params"]
    x = (np.asarray(state, np.float64) - np.asarray(norm.mean["state"])) / np.asarray(
        norm.std["state"])
    layers = sorted(policy, key=lambda name: int(name.split("_")[1]))
    for i, name in enumerate(layers):
        x = x @ np.asarray(policy[name]["kernel"]) + np.asarray(policy[name]["bias"])
        if i < len(layers) - 1:
            x = x / (1.0 + np.exp(-x))  # swish
    return a_max * np.tanh(x[..., 0])


def _assert_controller_is_the_actor(benv, make_policy, params):
    """policy_controller on the full observation acts as the numpy actor on what the env
    showed the actor in training (obs["state"]), within |a| <= a_max."""
    ctrl = brax_ppo.policy_controller(benv, make_policy)
    a_max, actions = benv.env.cfg.task.a_max, []
    for key in range(3):
        obs = benv.reset(jax.random.PRNGKey(key)).obs
        full = obs["privileged_state"]
        a, _ = ctrl.act(params, ctrl.init(params, full), full)
        np.testing.assert_allclose(float(a), _numpy_action(params, obs["state"], a_max),
                                   rtol=1e-5, atol=1e-7)
        assert abs(float(a)) <= a_max
        actions.append(float(a))
    return ctrl, actions


def test_policy_controller_is_the_numpy_actor(benv):
    """On untrained networks with made-up running statistics (no training needed): the
    controller's action is the actor written out in numpy, not the inference function it
    calls, so a wrong input, field order or scale fails."""
    from brax.training.acme import running_statistics, specs
    from brax.training.agents.ppo import networks as ppo_networks
    from ballbeam_mjx import rpo
    cfg = dataclasses.replace(presets.BRAX_PPO["smoke"], hidden=(16, 8))
    nets = rpo.make_networks(benv.env, brax_ppo.rpo_config(cfg))
    spec = {k: specs.Array(shape, jnp.dtype("float32")) for k, shape in benv.observation_size.items()}
    obs = {k: 0.3 * jax.random.normal(jax.random.PRNGKey(i), (64,) + shape) + 0.1 * i
           for i, (k, shape) in enumerate(benv.observation_size.items())}
    norm = running_statistics.update(running_statistics.init_state(spec), obs)
    # a large first-layer scale, so that tanh's saturation and the sign of the mean show
    policy = jax.tree_util.tree_map(lambda x: 4.0 * x, nets.policy_network.init(jax.random.PRNGKey(1)))
    params = (norm, policy, nets.value_network.init(jax.random.PRNGKey(2)))
    _, actions = _assert_controller_is_the_actor(benv, ppo_networks.make_inference_fn(nets), params)
    assert max(abs(a) for a in actions) > 0.05 * benv.env.cfg.task.a_max  # not all ~0


@pytest.mark.heavy
def test_stock_ppo_train_runs_on_the_adapter(benv, tmp_path, monkeypatch):
    """A few iterations of unchanged ppo.train (Brax's wrappers, pmap, its logger) with the
    actor on "state" and the critic on "privileged_state", on a jax without
    device_put_replicated (the GPU machine's: the adapter's replacement serves it); the
    training episodes' reward terms come back through EpisodeWrapper and add up to the
    episode return."""
    cfg = presets.BRAX_PPO["smoke"]
    assert cfg.num_epochs == 1 and cfg.episode_length * 2 <= cfg.num_timesteps // cfg.num_envs
    _without_device_put_replicated(monkeypatch)
    try:
        make_policy, params, metrics, history = brax_ppo.train_seed(benv, cfg, seed=0,
                                                                    log=lambda _: None)
    finally:
        jax.__dict__.pop("device_put_replicated", None)
    assert metrics and _finite(metrics) and _finite(params)
    assert {"training/policy_loss", "training/v_loss"} <= set(metrics)
    episodes = [h for h in history if "episode/sum_reward" in h]
    assert episodes, "no training episode finished"
    last = episodes[-1]
    assert all(np.isfinite(last[f"episode/{t}"]) for t in REWARD_TERMS)
    np.testing.assert_allclose(sum(last[f"episode/{t}"] for t in REWARD_TERMS),
                               last["episode/sum_reward"], rtol=1e-4)
    assert last["episode/length"] == cfg.episode_length

    # The trained policy as a Controller: a_max * tanh(mean) of the actor on the full 8.
    ctrl, _ = _assert_controller_is_the_actor(benv, make_policy, params)

    # Saved as a project policy file, it loads as RPO's policies do and acts the same.
    from ballbeam_mjx.policy import load_policy
    stacked = jax.tree_util.tree_map(lambda x: x[None], params)
    path = brax_ppo._export(tmp_path / "brax.msgpack", benv.env.cfg, cfg, stacked, {})
    _, ctrl2, params2, seeds, _ = load_policy(path)
    assert seeds == cfg.seeds
    first = jax.tree_util.tree_map(lambda x: x[0], params2)
    for key in range(3):
        full = benv.reset(jax.random.PRNGKey(key)).obs["privileged_state"]
        np.testing.assert_allclose(ctrl2.act(first, ctrl2.init(first, full), full)[0],
                                   ctrl.act(params, ctrl.init(params, full), full)[0],
                                   rtol=1e-5, atol=1e-7)


def test_stock_ppo_and_rpo_build_the_same_networks(benv, monkeypatch):
    """One network factory: what brax_ppo hands to stock ppo.train (called here as
    ppo.train calls it) and what the policy file's config rebuilds (rpo.make_networks, as
    policy.load_policy and the export do) are one set of networks: the same parameter trees
    for the same key, the same outputs and action distribution for the same parameters."""
    from brax.training.acme import running_statistics, specs
    from brax.training.agents.ppo import train as ppo_train
    from ballbeam_mjx import rpo
    cfg = dataclasses.replace(presets.BRAX_PPO["smoke"], hidden=(16, 8), init_noise_std=0.2)
    given = {}

    def fake_train(environment, **kwargs):
        given.update(kwargs)
        return None, None, {}

    monkeypatch.setattr(ppo_train, "train", fake_train)
    brax_ppo.train_seed(benv, cfg, seed=0, log=lambda _: None)
    stock = given["network_factory"](benv.observation_size, benv.action_size,
                                     preprocess_observations_fn=running_statistics.normalize)
    ours = rpo.make_networks(benv.env, brax_ppo.rpo_config(cfg))
    obs = {k: jax.random.normal(jax.random.PRNGKey(i), (5,) + shape)
           for i, (k, shape) in enumerate(benv.observation_size.items())}
    spec = {k: specs.Array(shape, jnp.dtype("float32")) for k, shape in benv.observation_size.items()}
    norm = running_statistics.update(running_statistics.init_state(spec), obs)
    out = {}
    for net in ("policy_network", "value_network"):
        p, q = (getattr(n, net).init(jax.random.PRNGKey(7)) for n in (stock, ours))
        assert jax.tree_util.tree_structure(p) == jax.tree_util.tree_structure(q)
        for x, y in zip(jax.tree_util.tree_leaves(p), jax.tree_util.tree_leaves(q)):
            np.testing.assert_array_equal(x, y)
        out[net] = getattr(stock, net).apply(norm, p, obs)
        np.testing.assert_array_equal(out[net], getattr(ours, net).apply(norm, p, obs))
    logits, raw = out["policy_network"], jax.random.normal(jax.random.PRNGKey(3), (5, 1))
    d_stock, d_ours = stock.parametric_action_distribution, ours.parametric_action_distribution
    np.testing.assert_array_equal(d_stock.log_prob(logits, raw), d_ours.log_prob(logits, raw))
    np.testing.assert_array_equal(d_stock.mode(logits), d_ours.mode(logits))
    # the initial std (raw std parameter 0) is the config's init_noise_std
    np.testing.assert_allclose(d_ours.create_dist(jnp.zeros((1, 2))).scale, 0.2, rtol=2e-3)


def test_ppo_train_failure_is_one_config_error(benv, monkeypatch):
    """On jax >= 0.10 ppo.train stops at ``jax.device_put_replicated`` (removed): the command
    reports the trainer's error in one line (simulated here: jax 0.9.2 still has it)."""
    from brax.training.agents.ppo import train as ppo_train

    def removed(*args, **kwargs):
        raise AttributeError("module 'jax' has no attribute 'device_put_replicated'\nmore")

    monkeypatch.setattr(ppo_train, "train", removed)
    with pytest.raises(ConfigError, match=r"ppo.train failed .*AttributeError: module 'jax' "
                                          r"has no attribute 'device_put_replicated'$"):
        brax_ppo.train_seed(benv, presets.BRAX_PPO["smoke"], seed=0, log=lambda _: None)


@pytest.mark.heavy
def test_seeds_side_by_side_train_as_one_after_another(benv):
    """Two seeds' ppo.train calls in threads of their own give each seed the parameters and
    history it gets alone (the CPU is deterministic), in seed order; the seeds differ."""
    cfg = dataclasses.replace(presets.BRAX_PPO["smoke"], num_seeds=2)
    quiet = lambda _: None
    _, apart, hist_apart = brax_ppo.train_seeds(benv, cfg, quiet, concurrent=False)
    _, together, hist_together = brax_ppo.train_seeds(benv, cfg, quiet, concurrent=True)
    assert list(hist_together) == ["0", "1"] == list(hist_apart)
    for a, b in zip(apart, together):
        for x, y in zip(jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    timing = ("wall", "sps")  # the clock's keys: wall_s, training/walltime, .../sps
    strip = lambda h: [{k: v for k, v in r.items() if not any(t in k for t in timing)} for r in h]
    assert strip(hist_apart["1"]) == strip(hist_together["1"])
    first = jax.tree_util.tree_leaves(apart[0])
    assert any(not np.array_equal(x, y) for x, y in zip(first, jax.tree_util.tree_leaves(apart[1])))

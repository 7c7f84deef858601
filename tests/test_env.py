"""The environment: jit/vmap, resets, observations, the velocity command, termination,
reward, and no recompilation of the jitted step."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ballbeam_mjx.model import ROPE_ANCHOR_OFFSET, static_rope_tension


def _leaves_equal(a, b):
    la, lb = jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)
    return len(la) == len(lb) and all(np.array_equal(np.asarray(x), np.asarray(y))
                                      for x, y in zip(la, lb))


def _run(step, state, actions):
    out = []
    for a in actions:
        state = step(state, a)
        out.append(state)
    return out


# ---- jit: no recompilation ---------------------------------------------------------------

def test_jitted_step_compiles_once(env):
    """A jit of its own (the shared ``step`` fixture's count depends on which tests ran
    before it on this worker): resets, step outputs and new actions all hit one executable."""
    jitted = jax.jit(env.step)

    def step(state, a):  # the action a strong float32, as in conftest's JitStep
        return jitted(state, jnp.asarray(a, jnp.float32))

    assert jitted._cache_size() == 0
    state = step(env.reset_to(0.4), 0.0)
    assert jitted._cache_size() == 1
    for a in (0.01, -0.02):
        state = step(state, a)
    # a fresh reset (uncommitted arrays) and a step output hit the same executable
    state = step(env.reset_to(0.6), 0.0)
    state = step(env.reset(jax.random.PRNGKey(3)), 0.0)
    jax.block_until_ready(state)
    assert jitted._cache_size() == 1


# ---- reset -----------------------------------------------------------------------------

@pytest.mark.parametrize("p_b", [0.1, 0.5, 0.9])
def test_reset_to_is_an_equilibrium(env, p_b):
    i, phys = env.idx, env.cfg.physics
    s = env.reset_to(p_b)
    d = s.data
    assert float(d.qpos[i.ball_qpos]) == pytest.approx(p_b)
    assert float(d.qpos[i.beam_qpos]) == 0.0
    np.testing.assert_array_equal(np.asarray(d.qvel), 0.0)
    drone = np.asarray(d.qpos[i.drone_qpos:i.drone_qpos + 7])
    np.testing.assert_allclose(drone[3:], [1.0, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(drone[:2], [phys.beam_length, 0.0], atol=1e-6)
    # rope taut: anchor exactly rope_length (plus a 1e-5 m pre-stretch) above the tip
    gap = drone[2] - ROPE_ANCHOR_OFFSET - phys.pivot_height
    assert gap == pytest.approx(phys.rope_length, abs=2e-5)
    assert gap >= phys.rope_length
    load = static_rope_tension(phys, p_b)
    assert float(s.tension) == pytest.approx(load, rel=1e-5)
    hover = phys.drone_mass * phys.gravity + load
    assert float(jnp.sum(d.ctrl)) == pytest.approx(hover, rel=1e-5)
    assert float(s.v_cmd) == 0.0 and float(s.a_prev) == 0.0 and int(s.t) == 0
    assert not bool(s.done)
    e0 = p_b - env.cfg.task.p_g
    assert float(s.e1) == pytest.approx(e0) and float(s.e2) == pytest.approx(e0)
    np.testing.assert_allclose(np.asarray(s.full_obs), [e0, 0, 0, 0, 0, 0, 0, 0], atol=1e-7)


def test_reset_is_deterministic_in_the_key(env, step):
    key = jax.random.PRNGKey(7)
    actions = [0.02, -0.01, 0.03]
    a = _run(step, env.reset(key), actions)
    b = _run(step, env.reset(key), actions)
    for sa, sb in zip(a, b):
        assert _leaves_equal(sa, sb)
    c = _run(step, env.reset(jax.random.PRNGKey(8)), actions)
    assert float(env.reset(key).full_obs[0]) != float(env.reset(jax.random.PRNGKey(8)).full_obs[0])
    assert not np.allclose(np.asarray(a[-1].full_obs), np.asarray(c[-1].full_obs))


@pytest.fixture(scope="module")
def keys():
    return jax.random.split(jax.random.PRNGKey(0), 256)


def test_reset_draws_the_ball_on_the_init_range(env, keys):
    task = env.cfg.task
    states = jax.vmap(env.reset)(keys)
    p = np.asarray(states.data.qpos[:, env.idx.ball_qpos])
    assert p.min() >= task.init_low == 0.05 and p.max() <= task.init_high == 0.95
    assert len(np.unique(p)) == len(p)
    # uniform: roughly a quarter per quarter of the range
    counts = np.histogram(p, bins=4, range=(task.init_low, task.init_high))[0]
    assert counts.min() > 40
    np.testing.assert_allclose(np.asarray(states.full_obs[:, 0]), p - task.p_g, atol=1e-6)


@pytest.mark.parametrize("e_goal", [0.05, 0.15, 0.3])
def test_init_outside_goal(env, keys, e_goal):
    task = dataclasses.replace(env.cfg.task, init_outside_goal=True, e_goal=e_goal)
    env_out = env.with_config(task=task)
    states = jax.vmap(env_out.reset)(keys)
    p = np.asarray(states.data.qpos[:, env.idx.ball_qpos])
    e = p - task.p_g
    assert np.all(np.abs(e) >= e_goal - 1e-6)
    assert p.min() >= task.init_low and p.max() <= task.init_high
    assert np.sum(e < 0) > 60 and np.sum(e > 0) > 60  # both sides of the goal
    np.testing.assert_allclose(np.asarray(states.e_goal), e_goal)
    # the per-call override (curriculum) of the default env
    p2 = np.asarray(jax.vmap(lambda k: env_out.reset(k, e_goal=0.3))(keys).full_obs[:, 0])
    assert np.all(np.abs(p2) >= 0.3 - 1e-6)


def test_observation_sizes(env):
    s = env.reset_to(0.3)
    assert env.obs_size == 8 and s.obs.shape == (8,) and s.full_obs.shape == (8,)
    task = dataclasses.replace(env.cfg.task, obs="pid")
    env_pid = env.with_config(task=task)
    s = env_pid.reset_to(0.3)
    assert env_pid.obs_size == 3 and s.obs.shape == (3,) and s.full_obs.shape == (8,)
    np.testing.assert_array_equal(np.asarray(s.obs), np.asarray(s.full_obs[:3]))
    out = jax.eval_shape(env_pid.step, s, jnp.float32(0.0))
    assert out.obs.shape == (3,) and out.full_obs.shape == (8,)


def test_observation_is_the_documented_vector(env, step):
    i = env.idx
    s0 = env.reset_to(0.8)
    s1 = step(s0, 0.05)
    s2 = step(s1, -0.02)
    e = [float(s.data.qpos[i.ball_qpos]) - 0.5 for s in (s0, s1, s2)]
    d = s2.data
    expected = [e[2], e[2] - e[1], e[2] - 2 * e[1] + e[0], float(d.qvel[i.ball_dof]),
                float(d.qpos[i.beam_qpos]), float(d.qvel[i.beam_dof]), 0.03, -0.02]
    np.testing.assert_allclose(np.asarray(s2.full_obs), expected, rtol=1e-5, atol=1e-7)
    np.testing.assert_array_equal(np.asarray(s2.obs), np.asarray(s2.full_obs))
    assert int(s2.t) == 2


# ---- vmap ------------------------------------------------------------------------------

_ACCELERATIONS = ("qacc", "efc_aref")


def test_vmapped_batch_equals_single_envs(env, step, vstep):
    p_b = jnp.asarray([0.15, 0.4, 0.6, 0.85], jnp.float32)
    actions = np.random.default_rng(0).uniform(-0.05, 0.05, (5, 4)).astype(np.float32)
    batch = jax.vmap(env.reset_to)(p_b)
    for a in actions:
        batch = vstep(batch, a)
    for j in range(4):
        s = env.reset_to(p_b[j])
        for a in actions[:, j]:
            s = step(s, a)
        single = jax.tree_util.tree_flatten_with_path(s)[0]
        batched = jax.tree_util.tree_leaves(jax.tree_util.tree_map(lambda x: x[j], batch))
        assert len(single) == len(batched)
        for (path, x), y in zip(single, batched):
            name = jax.tree_util.keystr(path)
            # accelerations are float32 sums of O(10 m/s^2) terms: 1e-5 of those
            atol = 1e-4 if any(k in name for k in _ACCELERATIONS) else 1e-5
            np.testing.assert_allclose(np.asarray(y), np.asarray(x), rtol=1e-5, atol=atol,
                                       err_msg=name)
    assert int(batch.t[0]) == 5
    # the batch really holds four different episodes
    assert len(np.unique(np.asarray(batch.full_obs[:, 6]))) == 4


# ---- velocity command ------------------------------------------------------------------

def test_velocity_command_saturates_at_v_max(env, step):
    task = env.cfg.task
    assert task.v_max == 0.1 and task.a_max == 0.05
    s = env.reset_to(0.5)
    v = []
    for _ in range(4):
        s = step(s, 0.05)
        v.append(float(s.v_cmd))
    np.testing.assert_allclose(v, [0.05, 0.1, 0.1, 0.1], rtol=1e-6)
    for _ in range(5):
        s = step(s, -0.05)
    assert float(s.v_cmd) == pytest.approx(-0.1)


@pytest.mark.parametrize("a,applied", [(1.0, 0.05), (-0.3, -0.05), (0.02, 0.02)])
def test_increment_is_clipped_to_a_max(env, step, a, applied):
    s = step(env.reset_to(0.5), a)
    assert float(s.a_prev) == pytest.approx(applied)
    assert float(s.v_cmd) == pytest.approx(applied)
    assert float(s.full_obs[7]) == pytest.approx(applied)


def test_command_law_pure(env):
    """v_k = clip(v_{k-1} + a, +-v_max); no cap when v_max is None; 'measured' mode."""
    s = env.reset_to(0.5).replace(v_cmd=jnp.float32(0.08))
    assert float(env.command(s, jnp.float32(0.05))) == pytest.approx(0.1)
    assert float(env.command(s, jnp.float32(-0.05))) == pytest.approx(0.03)
    env_none = env.with_config(task=dataclasses.replace(env.cfg.task, v_max=None))
    s = env_none.reset_to(0.5).replace(v_cmd=jnp.float32(2.0))
    assert float(env_none.command(s, jnp.float32(0.05))) == pytest.approx(2.05)
    env_meas = env.with_config(task=dataclasses.replace(env.cfg.task, velocity_mode="measured"))
    s = env_meas.reset_to(0.5)
    d = s.data
    s = s.replace(v_cmd=jnp.float32(0.07),
                  data=d.replace(qvel=d.qvel.at[env.idx.drone_dof + 2].set(0.02)))
    assert float(env_meas.command(s, jnp.float32(0.01))) == pytest.approx(0.03)


# ---- termination and reward ------------------------------------------------------------

def _place_drone_over_tip(env, state, theta):
    """Beam at theta with the drone moved so the rope stays (just) taut."""
    i, phys = env.idx, env.cfg.physics
    L = phys.beam_length
    q = state.data.qpos
    q = q.at[i.beam_qpos].set(theta)
    q = q.at[i.drone_qpos].set(L * np.cos(theta))
    q = q.at[i.drone_qpos + 2].set(phys.pivot_height + L * np.sin(theta)
                                   + phys.rope_length + ROPE_ANCHOR_OFFSET)
    return state.replace(data=state.data.replace(qpos=q))


@pytest.mark.parametrize("theta,done", [(0.35, True), (-0.35, True), (0.25, False),
                                         (-0.25, False)])
def test_termination_on_beam_angle(env, step, theta, done):
    s = step(_place_drone_over_tip(env, env.reset_to(0.5), theta), 0.0)
    th = float(s.full_obs[4])
    assert (abs(th) > env.cfg.task.theta_max) == done  # the angle stayed on its side
    assert bool(s.done) == done


@pytest.mark.parametrize("p_b,done", [(1.03, True), (-0.03, True), (0.97, False),
                                       (0.03, False)])
def test_termination_when_the_ball_leaves_the_beam(env, step, set_qpos, p_b, done):
    s = step(set_qpos(env.reset_to(0.5), env.idx.ball_qpos, p_b), 0.0)
    assert bool(s.done) == done


@pytest.mark.parametrize("p_b,theta", [(0.5, 0.0), (0.52, 0.0), (0.7, 0.1), (1.03, 0.0),
                                       (0.5, 0.35)])
def test_reward_is_the_documented_sum(env, step, p_b, theta):
    rw = env.cfg.reward
    s0 = _place_drone_over_tip(env, env.reset_to(p_b), theta)
    s = step(s0, 0.03)
    e, _, _, v_b, _, _, v, a = (float(x) for x in np.asarray(s.full_obs))
    e_goal = float(s.e_goal)
    expected = max(-rw.k1 * e**2 - rw.k2 * v_b**2 - rw.k3 * v**2 - rw.k4 * a**2, -rw.cost_cap)
    expected -= rw.k5 if bool(s.done) else 0.0
    if abs(e) < e_goal:
        expected += (rw.c - (rw.c - rw.c_min) / e_goal * abs(e)) * np.exp(-rw.k6 * abs(v_b))
    assert float(s.reward) == pytest.approx(expected, rel=1e-5, abs=1e-6)


def test_unrolled_low_level_loop_is_the_same_step(env, step):
    """PhysicsConfig.unroll_substeps writes the three low-level periods out as straight-line
    code (fewer loop launches on a GPU): the same arithmetic, bit for bit."""
    from ballbeam_mjx.env import BallBeamEnv
    unrolled = BallBeamEnv(dataclasses.replace(env.cfg, physics=dataclasses.replace(
        env.cfg.physics, unroll_substeps=True)))
    state = env.reset(jax.random.PRNGKey(3))
    a = jnp.float32(0.03)
    got = jax.jit(unrolled.step)(state, a)
    want = step(state, a)
    for x, y in zip(jax.tree_util.tree_leaves(got), jax.tree_util.tree_leaves(want)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_the_step_cost_is_capped_so_that_ending_early_never_pays():
    """Far from the goal and moving fast, a step costs more than cost_cap without the cap;
    with it, cost_cap / (1 - gamma) bounds every discounted future, and k5 is at least that
    (the trainer refuses a reward that breaks it)."""
    from ballbeam_mjx import rpo
    from ballbeam_mjx.config import ConfigError, RewardConfig
    from ballbeam_mjx.env import check_failure_dominates, reward_sum, reward_terms
    rw = RewardConfig()
    terms = reward_terms(rw, jnp.float32(0.5), jnp.float32(0.5), jnp.float32(0.5),
                         jnp.float32(0.05), jnp.bool_(False), jnp.float32(0.05))
    assert float(terms["r_object"] + terms["r_control"]) < -rw.cost_cap
    assert float(reward_sum(rw, terms)) == pytest.approx(-rw.cost_cap)
    gamma = rpo.TrainConfig().discounting
    check_failure_dominates(rw, gamma)
    steps = rpo.TrainConfig().discounting ** np.arange(300)
    assert rw.cost_cap * steps.sum() < rw.k5  # every 5 s episode's cost to go is below k5
    with pytest.raises(ConfigError, match="dropping the ball would pay"):
        check_failure_dominates(dataclasses.replace(rw, k5=50.0), gamma)

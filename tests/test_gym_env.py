"""The Gymnasium adapter (gym_env.py): Gymnasium's env checker passes on the single env,
a vector rollout equals the JAX env's trajectory for the same seeds, both autoreset modes
behave as declared from one compiled program, and bad arguments give one clear error.

Compiles: the vector env's step for N = 2 (both modes: one program), the single env's for
N = 1, and conftest's vmapped env step for the reference trajectory.
"""

from __future__ import annotations

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode, VectorEnv

import ballbeam_mjx
from ballbeam_mjx import gym_env
from ballbeam_mjx.config import ConfigError
from ballbeam_mjx.constants import RL_V_MAX
from ballbeam_mjx.observation import IDX

N, SEED = 2, 7
# env 0 pushes the beam over (terminates within the test's steps), env 1 balances gently
PUSH, STEPS = 1.0, 80


def actions(k: int) -> np.ndarray:
    return np.array([[PUSH], [0.5 * np.sin(k / 7.0)]], np.float32)


@pytest.fixture(scope="module")
def venv():
    return gymnasium.make_vec(ballbeam_mjx.GYM_ENV_ID, num_envs=N,
                              vectorization_mode="vector_entry_point")


@pytest.fixture(scope="module")
def next_step_run(venv):
    """(obs [STEPS+1, N, .], rewards, terminated, infos) of the NEXT_STEP env from SEED."""
    obs, _ = venv.reset(seed=SEED)
    out = {"obs": [obs], "reward": [], "terminated": [], "truncated": [], "info": []}
    for k in range(STEPS):
        o, r, term, trunc, info = venv.step(actions(k))
        for key, v in zip(("obs", "reward", "terminated", "truncated", "info"), (o, r, term, trunc, info)):
            out[key].append(v)
    return {k: (v if k == "info" else np.asarray(v)) for k, v in out.items()}


def test_registered_and_spaces(venv):
    assert isinstance(venv, VectorEnv) and isinstance(venv.unwrapped, gym_env.BallBeamVectorEnv)
    assert venv.metadata["autoreset_mode"] is AutoresetMode.NEXT_STEP
    assert venv.single_observation_space.shape == (8,) and venv.action_space.shape == (N, 1)
    # the module-prefixed id imports the package itself (Gymnasium 1.x's plugin route)
    pid = gymnasium.make("ballbeam_mjx:" + ballbeam_mjx.GYM_ENV_ID, obs="pid", v_max="none").unwrapped
    assert isinstance(pid, gym_env.BallBeamGymEnv)
    assert pid.observation_space.shape == (3,) and pid.obs_fields == ("e", "de", "dde")
    assert pid._batch.env.v_max == np.inf


def test_single_env_passes_gymnasiums_checker():
    env = gymnasium.make(ballbeam_mjx.GYM_ENV_ID)
    check_env(env.unwrapped, skip_render_check=True)
    obs, _ = env.reset(seed=SEED)
    again, _ = env.reset(seed=SEED)
    np.testing.assert_array_equal(obs, again)


def test_vector_rollout_is_the_jax_envs_trajectory(env, vstep, next_step_run):
    """Until env 0's episode ends: observations and rewards of BallBeamEnv from
    reset(PRNGKey(seed + i)) at the RL row's cap, stepped with a = a_max * action."""
    end = int(np.argmax(next_step_run["terminated"][:, 0]))
    assert 5 < end < STEPS - 2, "env 0 must terminate inside the run"
    keys = jnp.stack([jax.random.PRNGKey(SEED + i) for i in range(N)])
    s = jax.vmap(env.reset)(keys)
    s = s.replace(v_max=jnp.full((N,), RL_V_MAX, jnp.float32))
    np.testing.assert_allclose(next_step_run["obs"][0], s.obs, rtol=1e-6, atol=1e-7)
    for k in range(end + 1):
        s = vstep(s, env.cfg.task.a_max * jnp.asarray(actions(k)[:, 0]))
        np.testing.assert_allclose(next_step_run["obs"][k + 1], s.obs, rtol=1e-4, atol=1e-6)
        np.testing.assert_allclose(next_step_run["reward"][k], s.reward, rtol=1e-4, atol=1e-5)
        np.testing.assert_array_equal(next_step_run["terminated"][k], s.done)


def test_next_step_autoreset_and_metrics(env, next_step_run):
    r = next_step_run
    end = int(np.argmax(r["terminated"][:, 0]))
    info = r["info"][end]
    assert list(info["_metrics"]) == [True, False]
    assert info["metrics"]["FR"][0] == 1.0 and info["metrics"]["SR"][0] == 0.0
    assert info["metrics"]["CONT_s"][0] == pytest.approx(env.cfg.task.episode_s)
    # the next step resets env 0 (action ignored, reward 0) from the key chain's next key
    assert r["reward"][end + 1][0] == 0.0 and not r["terminated"][end + 1][0]
    first = env.reset(jax.random.fold_in(jax.random.PRNGKey(SEED), 4))
    np.testing.assert_allclose(r["obs"][end + 2][0], first.obs, rtol=1e-6, atol=1e-7)
    assert not r["truncated"].any()


def test_same_step_autoreset_shares_the_program(next_step_run):
    venv = gymnasium.make_vec(ballbeam_mjx.GYM_ENV_ID, num_envs=N, vectorization_mode="vector_entry_point",
                              autoreset_mode="SameStep")
    assert venv.metadata["autoreset_mode"] is AutoresetMode.SAME_STEP
    r = next_step_run
    end = int(np.argmax(r["terminated"][:, 0]))
    obs, _ = venv.reset(seed=SEED)
    for k in range(end + 1):
        obs, rew, term, trunc, info = venv.step(actions(k))
    assert term[0] and list(info["_final_obs"]) == [True, False]
    np.testing.assert_array_equal(info["final_obs"][0], r["obs"][end + 1][0])
    np.testing.assert_array_equal(obs[0], r["obs"][end + 2][0])  # the next episode's first
    np.testing.assert_array_equal(obs[1], r["obs"][end + 1][1])
    for key, value in info["final_info"]["metrics"].items():
        assert value[0] == r["info"][end]["metrics"][key][0]
    # one compile per (N, settings) serves both modes
    assert venv.unwrapped._batch._step is programs_step()
    assert programs_step()._cache_size() == 1


def programs_step():
    return gym_env.programs(gym_env.settings(), N)[1]


def test_noise_and_randomisation_reach_the_observation():
    """Reset only (no new step compile): noise on e, none on the commands."""
    clean, _ = gymnasium.make_vec(ballbeam_mjx.GYM_ENV_ID, num_envs=N).reset(seed=SEED)
    noisy, _ = gymnasium.make_vec(ballbeam_mjx.GYM_ENV_ID, num_envs=N, obs_noise=3.0,
                                  randomize=True, plants=2).reset(seed=SEED)
    e, v_rz = IDX.e, IDX.v_rz
    assert np.all(np.abs(noisy[:, e] - clean[:, e]) > 0)
    np.testing.assert_array_equal(noisy[:, v_rz], clean[:, v_rz])


@pytest.mark.parametrize("kwargs, words", [
    ({"obs": "bogus"}, "task.obs"),
    ({"v_max": -1}, "v_max"),
    ({"obs_noise": (2.0, 1.0)}, "obs_noise"),
    ({"randomize": (("ball_mass", 2.0, 1.0),)}, "randomisation"),
    ({"render_mode": "human"}, "render_mode"),
    ({"autoreset_mode": "Disabled"}, "autoreset_mode"),
    ({"num_envs": 0}, "num_envs"),
])
def test_bad_arguments_give_one_clear_error(kwargs, words):
    with pytest.raises(ConfigError) as err:
        if "autoreset_mode" in kwargs or "num_envs" in kwargs:
            gym_env.BallBeamVectorEnv(**kwargs)
        else:
            gymnasium.make_vec(ballbeam_mjx.GYM_ENV_ID, num_envs=N, **kwargs)
    assert words in str(err.value) and "\n" not in str(err.value)
    with pytest.raises(ConfigError, match="seed"):
        gym_env._seeds([1], N)


def test_rgb_array_render():
    env = gymnasium.make(ballbeam_mjx.GYM_ENV_ID, render_mode="rgb_array")
    env.reset(seed=SEED)
    frame = env.render()
    assert frame.shape == (240, 320, 3) and frame.dtype == np.uint8 and frame.std() > 5

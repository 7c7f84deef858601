"""The Gymnasium example's parts (examples/sb3_ppo.py) without its training: the SB3 VecEnv
adapter keeps SB3's contract, and the JAX copy of a torch policy acts as torch does.
Outside the suite (tests/), since torch is an optional extra: ``make gym-example`` installs
the ``[torch]`` extra (requirements-torch.lock) and runs these tests before training."""

from __future__ import annotations

import importlib.util

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
import pytest

import stable_baselines3  # noqa: F401 (the [torch] extra: make gym-example installs it)
import torch

import ballbeam_mjx  # noqa: F401
from ballbeam_mjx import gym_env
from ballbeam_mjx.config import REPO_ROOT, ConfigError

N, SEED = 2, 7


@pytest.fixture(scope="module")
def example():
    spec = importlib.util.spec_from_file_location("sb3_ppo", REPO_ROOT / "examples" / "sb3_ppo.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def sb3_env(example):
    venv = gymnasium.make_vec(ballbeam_mjx.GYM_ENV_ID, num_envs=N,
                              vectorization_mode="vector_entry_point", autoreset_mode="SameStep")
    return example.SB3VecEnv(venv)


def test_adapter_keeps_sb3s_contract(example, sb3_env):
    with pytest.raises(ConfigError, match="SAME_STEP"):
        example.SB3VecEnv(gymnasium.make_vec(ballbeam_mjx.GYM_ENV_ID, num_envs=N))
    sb3_env.seed(SEED)
    first = sb3_env.reset()
    np.testing.assert_array_equal(first, sb3_env.venv.reset(seed=SEED)[0])  # seeds s + i
    sb3_env.reset()
    push = np.array([[1.0], [0.0]], np.float32)  # env 0 tips the beam over
    for _ in range(200):
        obs, reward, dones, infos = sb3_env.step(push)
        if dones[0]:
            break
    assert dones[0] and not dones[1] and infos[1] == {}
    assert infos[0]["TimeLimit.truncated"] is False and infos[0]["metrics"]["FR"] == 1.0
    assert not np.array_equal(infos[0]["terminal_observation"], obs[0])  # obs: the next episode's


def test_jax_copy_of_the_torch_policy_acts_as_torch(example, sb3_env):
    from stable_baselines3.common.vec_env import VecNormalize
    norm = VecNormalize(sb3_env, norm_obs=True, norm_reward=False)
    rng = np.random.default_rng(0)  # statistics that are not the identity
    norm.obs_rms.mean = rng.normal(size=8) * 0.1
    norm.obs_rms.var = rng.uniform(0.01, 2.0, size=8)
    model = example.ppo(norm, seed=0, n_steps=8)
    for p in model.policy.parameters():  # a mean far from zero, so the clip is exercised
        p.data.add_(0.3 * torch.randn_like(p))
    params = jax.tree_util.tree_map(jnp.asarray, example.actor_params(model, norm))
    env = gym_env.core(gym_env.settings()).env
    assert example.check_copy(model, norm, params, env, episodes=64) < 1e-5
    ctrl = example.jax_controller(env)
    full = env.reset(jax.random.PRNGKey(SEED)).full_obs
    a, _ = ctrl.act(params, ctrl.init(params, full), full)
    torch_a, _ = model.predict(norm.normalize_obs(np.asarray(full)[None]), deterministic=True)
    assert float(a) == pytest.approx(env.cfg.task.a_max * float(torch_a[0, 0]), abs=1e-7)

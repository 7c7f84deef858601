"""The training's batch of episodes: num_envs episodes of the env as pure functions, each
restarted fresh when it ends, through the sensors and on a bank of plants when training
asks for them; and what the actor is shown of an episode (the same functions serve the
policy as a Controller in the evaluation, rpo.make_policy_controller).

Brax's wrappers do this job for its own trainers (VmapWrapper, AutoResetWrapper); ours
differ in that a finished episode restarts from a fresh random state (Brax's replays each
env's first one), and in the sensors (noise, a frame stack) and plants of Table V's
training, which Brax's envs do not carry.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Callable, NamedTuple

import flax.struct
import jax
import jax.numpy as jnp

from . import observation, randomize, sensing
from .env import BallBeamEnv
from .observation import actor_input  # the one selection of the actor's inputs (here for its callers)

if TYPE_CHECKING:
    from .rpo import TrainConfig


# ---- what the actor is shown ------------------------------------------------------------
def actor_size(env: BallBeamEnv, cfg: "TrainConfig") -> int:
    """The actor's input size: the task's observation, times the frames of a stack."""
    return env.obs_size * max(1, cfg.history)


def actor_mask(obs_mask, history: int, frames=None):
    """The actor's mask over what it is shown: ``obs_mask`` [SIZE] for one observation, or
    with a ``history`` of K frames a [K, SIZE] mask that also hides frames >= ``frames``
    (traced: runs with and without memory train side by side)."""
    if history == 0:
        return obs_mask
    frames = history if frames is None else frames
    shown = (jnp.arange(history) < frames).astype(jnp.float32)
    return shown[:, None] * obs_mask[None, :]


# ---- the batch of episodes --------------------------------------------------------------
@flax.struct.dataclass
class Sensed:
    """Per env, when training through the sensors: their state, this episode's noise
    scale and plant (an index into the bank), and what the actor is shown now."""

    sensors: sensing.SensorState
    noise: jnp.ndarray
    plant: jnp.ndarray  # int32
    obs: jnp.ndarray  # the actor's input (actor_input of what the sensors show)


def rows_where(cond, a, b):
    """Per env (leading axis), a where ``cond`` else b, over whole pytrees: the finished
    episodes' rows replaced by fresh ones."""
    return jax.tree_util.tree_map(
        lambda x, y: jnp.where(jnp.reshape(cond, cond.shape + (1,) * (y.ndim - 1)), x, y), a, b)


class BatchEnv(NamedTuple):
    """A training run's num_envs episodes as pure functions (:func:`make_batch_env`)."""

    fresh: Callable  # (key, e_goal, v_max, obs_mask, actor mask) -> (EnvState, Sensed or None)
    step: Callable  # (states, actions, plant indices or None) -> EnvState
    sense: Callable  # (Sensed, true full observations, actor mask) -> Sensed


def make_batch_env(env: BallBeamEnv, cfg: "TrainConfig") -> BatchEnv:
    """Reset and step of num_envs episodes; through the sensors (cfg.sensed) each episode
    also holds its noise scale, its plant of the bank (cfg.randomize) and its sensors."""
    bank = randomize.make_bank(env.cfg.physics, cfg.randomize, cfg.plants, cfg.plant_seed)

    def v_reset(keys, e_goal, v_max, obs_mask, plant=None):
        """Fresh episodes (of the bank's plants ``plant``); the cap and the observation mask
        are per training run, so runs that differ only in them (the ablations' conditions)
        train side by side in one vmapped program."""
        n = keys.shape[0]
        if plant is None:
            states = jax.vmap(env.reset, in_axes=(0, None))(keys, e_goal)
        else:
            states = jax.vmap(lambda k, i: env.reset(k, e_goal, randomize.pick(bank, i)))(keys, plant)
        return states.replace(
            v_max=jnp.full((n,), v_max, jnp.float32),
            obs_mask=jnp.broadcast_to(jnp.asarray(obs_mask, jnp.float32), (n, observation.SIZE)))

    def v_step(state, action, plant=None):
        if bank is None:
            return jax.vmap(env.step)(state, action)
        plant_step = lambda s, a, i: env.step(s, a, randomize.swap(env.model, randomize.pick(bank, i)))
        return jax.vmap(plant_step)(state, action, plant)

    def sense(sensed: Sensed, full_obs, mask) -> Sensed:
        """One step of the sensors (sensing.observe) on every env's true observation."""
        filt = None if cfg.obs_filter is None else (*cfg.obs_filter, env.cfg.task.dt)
        seen, sensors = jax.vmap(lambda st, o, n: sensing.observe(st, o, n, filt=filt))(
            sensed.sensors, full_obs, sensed.noise)
        obs = jax.vmap(actor_input, in_axes=(0, None, None))(seen, mask, env.obs_idx)
        return sensed.replace(sensors=sensors, obs=obs)

    def fresh(key, e_goal, v_max, obs_mask, mask):
        """num_envs new episodes: (env states, Sensed or None). Through the sensors, each
        draws its plant and noise scale, and its sensors start on its first observation."""
        n = cfg.num_envs
        keys = jax.random.split(key, n)
        if not cfg.sensed:
            return v_reset(keys, e_goal, v_max, obs_mask), None
        k_plant, k_noise, k_sens = jax.random.split(jax.random.fold_in(key, 1), 3)
        plant = (jnp.zeros(n, jnp.int32) if bank is None
                 else jax.random.randint(k_plant, (n,), 0, randomize.size(bank)))
        lo, hi = cfg.obs_noise or (0.0, 0.0)
        noise = jax.random.uniform(k_noise, (n,), minval=lo, maxval=hi)
        state = v_reset(keys, e_goal, v_max, obs_mask, None if bank is None else plant)
        sensors = jax.vmap(lambda o, k: sensing.init(o, k, cfg.history))(
            state.full_obs, jax.random.split(k_sens, n))
        blank = jnp.zeros((n, actor_size(env, cfg)), jnp.float32)
        return state, sense(Sensed(sensors, noise, plant, blank), state.full_obs, mask)

    return BatchEnv(fresh=fresh, step=v_step, sense=sense)

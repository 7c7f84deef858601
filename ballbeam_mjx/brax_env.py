"""The ball-beam task behind Brax's ``Env`` interface, so Brax's wrappers and trainers run on it.

``BraxBallBeam`` follows ``brax.envs.base.Env``: ``reset(rng)`` and ``step(state, action)``
return a Brax ``State`` whose

* ``obs`` is ``{"state": actor observation, "privileged_state": the whole vector}`` (the keys
  ``ppo_networks.make_ppo_networks(policy_obs_key=..., value_obs_key=...)`` reads);
* ``reward`` and ``done`` (float32, as Brax's wrappers expect) are ``BallBeamEnv.step``'s;
* ``metrics`` holds each reward term (r_object, r_control, r_failure, r_goal, and r_cap,
  what the step-cost cap gives back), which
  Brax's EpisodeWrapper sums per episode and its evaluator reports as ``eval/episode_*``;
* ``pipeline_state`` is the whole ``EnvState``: physics AND controller memory;
* ``info["controller"]`` shows the controller memory after the step just taken (v_cmd,
  a_prev, e1, e2 and the SE(3) controller's state), e.g. for ``acting.generate_unroll``'s
  ``extra_fields``.

Why the memory lives in ``pipeline_state`` and ``info`` only mirrors it: Brax's
AutoResetWrapper restores ``pipeline_state`` and ``obs`` of a finished episode to the
episode's first ones, and nothing else. An episode also ends when EpisodeWrapper truncates
it, which the env never sees; memory held only in ``info`` (v_cmd, the velocity
integrator) would then leak from one episode into the next. In ``pipeline_state`` it is
reset with the physics. Like EpisodeWrapper's ``episode_metrics``, ``info["controller"]``
describes the step just taken, before any auto-reset.

Actions are in [-1, 1] (a tanh policy's range) and scaled by a_max; one compiled step
serves any wrapper stack, since the adapter only reshapes what ``BallBeamEnv`` computes.
"""

from __future__ import annotations

from typing import Union

import jax
import jax.numpy as jnp
import numpy as np
from brax.envs.base import Env, State
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from .config import EnvConfig
from .env import BallBeamEnv, EnvState, reward_terms
from .observation import IDX, SIZE

# The reward's terms; r_cap is what the step-cost cap (RewardConfig.cost_cap) gives back, so
# the terms add up to the reward (env.reward_sum).
REWARD_TERMS = ("r_object", "r_control", "r_failure", "r_goal", "r_cap")


def device_put_replicated(x, devices):
    """``x`` (a pytree) replicated on ``devices``, stacked on a new leading axis: what
    ``jax.device_put_replicated`` did before jax 0.10 removed it, written as brax's main
    branch replaced it after 0.14.2 (a stack put with a NamedSharding over a 1-D mesh), so
    stock ``ppo.train`` (brax 0.14.2, which calls it) runs on the GPU machine's jax 0.11."""
    sharding = NamedSharding(Mesh(np.asarray(devices), ("devices",)), PartitionSpec("devices"))
    return jax.tree_util.tree_map(
        lambda a: jax.device_put(jnp.stack([jnp.asarray(a)] * len(devices)), sharding), x)


def ensure_device_put_replicated() -> bool:
    """Install :func:`device_put_replicated` as ``jax.device_put_replicated`` where this jax
    lacks it (0.10 and later raise AttributeError on the name); True if it was installed.
    A jax that still has it keeps its own."""
    try:
        jax.device_put_replicated  # noqa: B018 (the lookup is the test)
        return False
    except AttributeError:
        jax.device_put_replicated = device_put_replicated
        return True


def observation(s: EnvState) -> dict:
    """Actor and privileged critic inputs (the same pair rpo.py trains on)."""
    return {"state": s.obs, "privileged_state": s.full_obs}


def controller_memory(s: EnvState) -> dict:
    """What the next step depends on besides the physics: command, history, SE(3) state."""
    return {"v_cmd": s.v_cmd, "a_prev": s.a_prev, "e1": s.e1, "e2": s.e2, "geo": s.geo}


class BraxBallBeam(Env):
    """``BallBeamEnv`` as a ``brax.envs.base.Env`` (one env; Brax's VmapWrapper batches it)."""

    def __init__(self, env: Union[BallBeamEnv, EnvConfig, None] = None):
        if env is None:
            env = BallBeamEnv()
        elif isinstance(env, EnvConfig):
            env = BallBeamEnv(env)
        self.env = env
        self.a_max = float(env.cfg.task.a_max)

    def _state(self, s: EnvState, metrics: dict, info: dict) -> State:
        info = dict(info, controller=controller_memory(s))
        return State(pipeline_state=s, obs=observation(s), reward=s.reward,
                     done=s.done.astype(jnp.float32), metrics=metrics, info=info)

    def reset(self, rng) -> State:
        """A fresh random episode (docs/task.md, the MDP), reward terms zero."""
        s = self.env.reset(rng)
        zero = jnp.zeros((), jnp.float32)
        return self._state(s, {k: zero for k in REWARD_TERMS}, {})

    def step(self, state: State, action) -> State:
        """One 60 Hz step of ``BallBeamEnv`` with a = a_max * action[0]."""
        prev: EnvState = state.pipeline_state
        a = self.a_max * jnp.reshape(jnp.asarray(action, jnp.float32), ())
        s = self.env.step(prev, a)
        terms = reward_terms(self.env.cfg.reward, s.full_obs[IDX.e], s.full_obs[IDX.v_b], s.v_cmd,
                             s.a_prev, s.done, prev.e_goal)
        terms["r_cap"] = s.reward - sum(terms.values())
        # Keep keys a wrapper added (EvalWrapper puts "reward" in metrics).
        metrics = dict(state.metrics, **{k: jnp.asarray(v, jnp.float32) for k, v in terms.items()})
        return self._state(s, metrics, state.info)

    @property
    def observation_size(self) -> dict:
        return {"state": (self.env.obs_size,), "privileged_state": (SIZE,)}

    @property
    def action_size(self) -> int:
        return 1

    @property
    def backend(self) -> str:
        return "mjx"

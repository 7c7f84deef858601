"""The ball-beam task as a Gymnasium 1.x env and vector env, for PyTorch trainers.

``gymnasium.make("BallBeam-v0")`` is one episode (:class:`BallBeamGymEnv`);
``gymnasium.make_vec("BallBeam-v0", num_envs=N, vectorization_mode="vector_entry_point")``
is N episodes stepped by ONE jitted MJX call (:class:`BallBeamVectorEnv`). ``import
ballbeam_mjx`` registers the id; ``gymnasium.make("ballbeam_mjx:BallBeam-v0")`` imports the
package itself (Gymnasium 1.x reads no plugin entry points).

The choices follow brax_env.py's, Brax's adapter:

* actions are in [-1, 1] (a tanh or clipped Gaussian policy's range) and scaled by a_max;
* the observation is the actor's (``obs``: a subset of observation.SUBSETS, its fields in
  ``env.unwrapped.obs_fields``), float32, unbounded;
* reward and termination are ``BallBeamEnv.step``'s; an episode is truncated after the
  task's ``episode_s`` (5 s, training's episodes), counted inside the jitted step, so the
  episode's metrics see the truncation.

Beyond Brax's: a finished episode restarts from a FRESH random state (batch_env.py's rule:
Brax's AutoResetWrapper replays each env's first one), through the same sensors and
plants as RPO's training (``obs_noise``: a noise scale, or a (low, high) range drawn per
episode, times sensing.NOISE_STD; ``randomize``: a bank of ``plants`` plants,
randomize.py), and at each episode's end ``info["metrics"]`` holds the evaluation's
per-episode metrics of it (SR, SE_mm, CONT_s, CLIT_s, FR: evaluate.metric_update and
metric_finish over the episode's ``episode_s``).

Seeding, by Gymnasium's rules: ``reset(seed=s)`` seeds env i with s + i (a vector env; a
list gives each its own), ``reset()`` continues each env's key chain, and an unseeded
first reset draws its seeds from ``np_random``. The first episode of an env seeded s
starts from ``BallBeamEnv.reset(jax.random.PRNGKey(s))``; each later one from a key
folded from the one before (:func:`fresh`).

Autoreset (``metadata["autoreset_mode"]``, a vector env's ``autoreset_mode`` argument):
NEXT_STEP (Gymnasium's default: the step after an episode's end resets it, ignoring its
action, reward 0) or SAME_STEP (the step that ends an episode returns the next one's first
observation; the last one is ``info["final_obs"]``, the ended step's info
``info["final_info"]``). The mode is a traced flag: both share one compiled program,
compiled once per (N, settings) per process (:func:`programs`). The single env is a batch
of one, stepped in NEXT_STEP mode: stepping on after an episode's end starts a new one.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, NamedTuple, Optional, Sequence, Union

import flax.struct
import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
from gymnasium import spaces
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from . import randomize, sensing
from .cap import CapError, VelocityCap
from .config import ConfigError, EnvConfig, EvalConfig
from .constants import RL_V_MAX
from .env import BallBeamEnv, EnvState
from .evaluate import MetricAcc, metric_finish, metric_init, metric_update
from .observation import IDX, actor_input

MODES = {m.value: m for m in (AutoresetMode.NEXT_STEP, AutoresetMode.SAME_STEP)}
METRICS = ("SR", "SE_mm", "CONT_s", "CLIT_s", "FR")


# ---- settings ------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class GymSettings:
    """Everything the compiled programs depend on (hashable: the cache key of programs)."""

    env: EnvConfig
    obs_noise: tuple[float, float] = (0.0, 0.0)  # per-episode scale ~ U[lo, hi] x NOISE_STD
    randomize: tuple = ()  # ((physics field, low, high) scales, ...): randomize.py
    plants: int = 64
    plant_seed: int = 0


def settings(obs: str = "full", v_max: Any = RL_V_MAX, obs_noise: Any = 0.0,
             randomize: Any = (), plants: int = 64, plant_seed: int = 0,
             episode_s: Optional[float] = None, env_config: Optional[EnvConfig] = None) -> GymSettings:
    """The ``make`` keyword arguments as validated settings, or a one-line ConfigError.
    ``v_max``: a cap's spelling (None / "none": no cap; default the RL row's 0.5 m/s);
    ``randomize``: True for randomize.DEFAULT_RANGES, or ranges; ``env_config``: the base
    EnvConfig the other arguments edit."""
    base = EnvConfig() if env_config is None else env_config
    if not isinstance(base, EnvConfig):
        raise ConfigError(f"env_config must be an EnvConfig, got {type(base).__name__}")
    try:
        cap = VelocityCap.parse(v_max).value
    except CapError as err:
        raise ConfigError(f"v_max: {err}") from None
    task = dataclasses.replace(base.task, obs=obs, v_max=cap,
                               episode_s=base.task.episode_s if episode_s is None else episode_s)
    cfg = dataclasses.replace(base, task=task).validate()
    return GymSettings(env=cfg, obs_noise=_noise_range(obs_noise),
                       randomize=_ranges(randomize), plants=_count("plants", plants, 1),
                       plant_seed=_count("plant_seed", plant_seed, 0))


def _noise_range(x) -> tuple[float, float]:
    try:
        lo, hi = (float(x), float(x)) if np.isscalar(x) else (float(x[0]), float(x[1]))
        if not np.isscalar(x) and len(x) != 2:
            raise ValueError
    except (TypeError, ValueError, IndexError, KeyError):
        lo = hi = -1.0
    if not 0.0 <= lo <= hi < np.inf:
        raise ConfigError(f"obs_noise must be a scale >= 0 or a (low, high) range with "
                          f"0 <= low <= high, got {x!r}")
    return lo, hi


def _ranges(x) -> tuple:
    if x is True:
        return randomize.DEFAULT_RANGES
    if x is False or x is None:
        return ()
    try:
        return randomize.validate_ranges(x)
    except TypeError:
        raise ConfigError(f"randomize must be True, False or ((field, low, high), ...), "
                          f"got {x!r}") from None


def _count(name: str, x, least: int) -> int:
    if isinstance(x, bool) or not isinstance(x, (int, np.integer)) or x < least:
        raise ConfigError(f"{name} must be an integer >= {least}, got {x!r}")
    return int(x)


# ---- one episode as pure functions -----------------------------------------------------------
@flax.struct.dataclass
class Episode:
    """One env's episode: the env state, its sensors, noise scale and plant, the metrics so
    far, the key of the next episode, what the actor sees, and whether it just ended."""

    state: EnvState
    sensors: sensing.SensorState
    noise: jnp.ndarray
    plant: jnp.ndarray  # int32 index into the bank (0 without one)
    acc: MetricAcc
    key: jnp.ndarray  # the next episode's key
    obs: jnp.ndarray  # the actor's observation (through the sensors)
    ended: jnp.ndarray  # NEXT_STEP mode: the last step ended it, the next one resets it


class Core(NamedTuple):
    """The static parts the pure functions close over (one per GymSettings)."""

    env: BallBeamEnv
    bank: Optional[randomize.Plant]
    settings: GymSettings
    eval_cfg: EvalConfig


@functools.lru_cache(maxsize=16)
def core(s: GymSettings) -> Core:
    """The env and plant bank of ``s``, built once per process (so are its programs)."""
    bank = randomize.make_bank(s.env.physics, s.randomize, s.plants, s.plant_seed)
    return Core(BallBeamEnv(s.env), bank, s, EvalConfig())


def _see(c: Core, sensors, full_obs, noise, mask):
    seen, sensors = sensing.observe(sensors, full_obs, noise)
    return actor_input(seen, mask, c.env.obs_idx), sensors


def fresh(c: Core, key) -> Episode:
    """A new episode from ``key``: ``env.reset(key)`` (of a plant of the bank drawn from
    fold_in(key, 1)), its noise scale from fold_in(key, 2), sensors keyed fold_in(key, 3),
    the next episode's key fold_in(key, 4). The actor's first observation goes through the
    sensors, as in training (batch_env.make_batch_env)."""
    lo, hi = c.settings.obs_noise
    plant = (jnp.zeros((), jnp.int32) if c.bank is None
             else jax.random.randint(jax.random.fold_in(key, 1), (), 0, randomize.size(c.bank)))
    state = c.env.reset(key, plant=None if c.bank is None else randomize.pick(c.bank, plant))
    noise = jax.random.uniform(jax.random.fold_in(key, 2), (), minval=lo, maxval=hi)
    sensors = sensing.init(state.full_obs, jax.random.fold_in(key, 3))
    obs, sensors = _see(c, sensors, state.full_obs, noise, state.obs_mask)
    acc = metric_update(metric_init(), 0, jnp.abs(state.full_obs[IDX.e]), state.done,
                        c.eval_cfg.settle_tol)
    return Episode(state=state, sensors=sensors, noise=noise, plant=plant, acc=acc,
                   key=jax.random.fold_in(key, 4), obs=obs, ended=jnp.zeros((), bool))


def advance(c: Core, ep: Episode, action):
    """One 60 Hz step of an episode with a = a_max * clip(action, -1, 1):
    (episode, reward, terminated, truncated, its metrics were it to end here)."""
    env, task = c.env, c.env.cfg.task
    a = task.a_max * jnp.clip(jnp.reshape(action, ()).astype(jnp.float32), -1.0, 1.0)
    model = None if c.bank is None else randomize.swap(env.model, randomize.pick(c.bank, ep.plant))
    s = env.step(ep.state, a, model)
    obs, sensors = _see(c, ep.sensors, s.full_obs, ep.noise, s.obs_mask)
    abs_e = jnp.abs(s.full_obs[IDX.e])
    acc = metric_update(ep.acc, s.t, abs_e, s.done, c.eval_cfg.settle_tol)
    n = task.episode_steps
    truncated = (s.t >= n) & ~s.done
    # A terminated episode is out of the zone from its end to the horizon, as the
    # evaluation's frozen rollout counts it: one more sample at the horizon says so.
    at_end = jax.tree_util.tree_map(lambda x, y: jnp.where(s.done, x, y),
                                    metric_update(acc, n, abs_e, s.done, c.eval_cfg.settle_tol), acc)
    metrics = metric_finish(at_end, n, task.dt, c.eval_cfg)
    ep = ep.replace(state=s, sensors=sensors, acc=acc, obs=obs)
    return ep, s.reward, s.done, truncated, metrics


def _where(cond, a, b):
    return jax.tree_util.tree_map(lambda x, y: jnp.where(cond, x, y), a, b)


def step_one(c: Core, ep: Episode, action, same_step):
    """One env's step with autoreset (``same_step``: traced bool, the mode): (episode,
    outputs). NEXT_STEP: an episode that ended at the last step restarts now, its action
    ignored, reward 0. SAME_STEP: an episode that ends now restarts now; ``final_obs`` is
    its last observation."""
    skip = ep.ended  # only ever set in NEXT_STEP mode
    nxt, reward, term, trunc, metrics = advance(c, ep, action)
    ended = (term | trunc) & ~skip
    new = _where(skip | (same_step & ended), fresh(c, ep.key), nxt)
    new = new.replace(ended=ended & ~same_step)
    out = {"obs": new.obs, "reward": jnp.where(skip, 0.0, reward).astype(jnp.float32),
           "terminated": term & ~skip, "truncated": trunc & ~skip, "ended": ended,
           "final_obs": nxt.obs, "metrics": metrics}
    return new, out


@functools.lru_cache(maxsize=16)
def programs(s: GymSettings, num_envs: int):
    """The jitted (reset, step) of ``num_envs`` episodes, compiled once per (settings, N):
    ``reset(keys [N, 2]) -> Episode`` and ``step(episodes, actions [N, 1], same_step) ->
    (episodes, outputs)``."""
    c = core(s)
    reset = jax.jit(jax.vmap(lambda k: fresh(c, k)))
    step = jax.jit(jax.vmap(lambda e, a, m: step_one(c, e, a, m), in_axes=(0, 0, None)))
    return reset, step


def seed_keys(seeds: Sequence[int]) -> jnp.ndarray:
    """PRNGKey(seed) for each seed in [0, 2**32), [N, 2], in one call (N = 1024 seeds one
    by one take a second)."""
    return jax.vmap(jax.random.PRNGKey)(jnp.asarray(np.asarray(seeds, np.uint32)))


def _seeds(seed, num_envs: int) -> Optional[list[int]]:
    """Gymnasium's vector seeding: an int s seeds env i with s + i; a list one each."""
    if seed is None:
        return None
    seeds = [seed + i for i in range(num_envs)] if isinstance(seed, (int, np.integer)) else list(seed)
    if len(seeds) != num_envs or not all(isinstance(x, (int, np.integer)) and 0 <= x < 2**32
                                         for x in seeds):
        raise ConfigError(f"seed must be None, an integer or {num_envs} integers in "
                          f"[0, 2**32), got {seed!r}")
    return [int(x) for x in seeds]


# ---- the shared host side ------------------------------------------------------------------
class _Batch:
    """N episodes on the device and the host calls on them (both envs are built on it)."""

    def __init__(self, num_envs: int, s: GymSettings):
        self.num_envs, self.settings = num_envs, s
        self.env = core(s).env
        self._reset, self._step = programs(s, num_envs)
        self.episodes: Optional[Episode] = None

    def reset(self, seeds: Optional[list[int]], rng: np.random.Generator) -> np.ndarray:
        if seeds is not None:
            keys = seed_keys(seeds)
        elif self.episodes is None:
            keys = seed_keys(rng.integers(0, 2**31, self.num_envs))
        else:
            keys = self.episodes.key
        self.episodes = self._reset(keys)
        return np.asarray(self.episodes.obs)

    def step(self, actions, same_step: bool) -> dict:
        if self.episodes is None:
            raise gymnasium.error.ResetNeeded("call reset() before step()")
        a = np.asarray(actions, np.float32).reshape(self.num_envs, 1)
        self.episodes, out = self._step(self.episodes, a, jnp.asarray(same_step))
        return jax.device_get(out)

    def frames(self, height: int = 240, width: int = 320) -> np.ndarray:
        """RGB frames [N, H, W, 3] of the current states (render.frames, goal marked)."""
        from . import render  # OpenGL set-up only when a frame is asked for
        qpos = np.asarray(self.episodes.state.data.qpos).reshape(self.num_envs, -1)
        return render.frames(self.env.mj_model, qpos, height=height, width=width,
                             goal=self.env.cfg.task.p_g)


def _obs_space(env: BallBeamEnv) -> spaces.Box:
    return spaces.Box(-np.inf, np.inf, (env.obs_size,), np.float32)


ACTION_SPACE = spaces.Box(-1.0, 1.0, (1,), np.float32)


def _render_mode(mode: Optional[str]) -> Optional[str]:
    if mode not in (None, "rgb_array"):
        raise ConfigError(f"render_mode must be None or 'rgb_array', got {mode!r}")
    return mode


class BallBeamGymEnv(gymnasium.Env):
    """One episode as a ``gymnasium.Env`` (keyword arguments: :func:`settings`)."""

    metadata = {"render_modes": ["rgb_array"], "render_fps": 60}

    def __init__(self, render_mode: Optional[str] = None, **kwargs):
        self.render_mode = _render_mode(render_mode)
        self._batch = _Batch(1, settings(**kwargs))
        self.observation_space = _obs_space(self._batch.env)
        self.action_space = ACTION_SPACE
        self.obs_fields = self._batch.env.layout.fields

    def reset(self, *, seed: Optional[int] = None, options: Optional[dict] = None):
        super().reset(seed=seed)
        return self._batch.reset(_seeds(seed, 1), self.np_random)[0], {}

    def step(self, action):
        out = self._batch.step(action, same_step=False)
        ended = bool(out["ended"][0])
        info = {"metrics": {k: float(out["metrics"][k][0]) for k in METRICS}} if ended else {}
        return (out["obs"][0], float(out["reward"][0]), bool(out["terminated"][0]),
                bool(out["truncated"][0]), info)

    def render(self):
        if self.render_mode == "rgb_array":
            return self._batch.frames()[0]
        return None


class BallBeamVectorEnv(VectorEnv):
    """``num_envs`` episodes as a ``gymnasium.vector.VectorEnv``, one jitted MJX call per
    step (keyword arguments: :func:`settings`; ``autoreset_mode``: MODES)."""

    def __init__(self, num_envs: int = 1, render_mode: Optional[str] = None,
                 autoreset_mode: Union[str, AutoresetMode] = AutoresetMode.NEXT_STEP, **kwargs):
        mode = getattr(autoreset_mode, "value", autoreset_mode)
        if mode not in MODES:
            raise ConfigError(f"autoreset_mode must be one of {sorted(MODES)}, got {autoreset_mode!r}")
        self.metadata = {"render_modes": ["rgb_array"], "render_fps": 60,
                         "autoreset_mode": MODES[mode]}
        self.render_mode = _render_mode(render_mode)
        self.num_envs = _count("num_envs", num_envs, 1)
        self._batch = _Batch(self.num_envs, settings(**kwargs))
        self.single_observation_space = _obs_space(self._batch.env)
        self.single_action_space = ACTION_SPACE
        self.observation_space = batch_space(self.single_observation_space, self.num_envs)
        self.action_space = batch_space(self.single_action_space, self.num_envs)
        self.obs_fields = self._batch.env.layout.fields

    @property
    def same_step(self) -> bool:
        return self.metadata["autoreset_mode"] is AutoresetMode.SAME_STEP

    def reset(self, *, seed=None, options: Optional[dict] = None):
        seeds = _seeds(seed, self.num_envs)
        super().reset(seed=seeds[0] if seeds else None)
        return self._batch.reset(seeds, self.np_random), {}

    def step(self, actions):
        out = self._batch.step(actions, self.same_step)
        ended = out["ended"]
        info: dict = {}
        if ended.any():
            ended_info = {"metrics": out["metrics"], "_metrics": ended}
            if self.same_step:
                info = {"final_obs": out["final_obs"], "_final_obs": ended,
                        "final_info": ended_info, "_final_info": ended}
            else:
                info = ended_info
        return out["obs"], out["reward"], out["terminated"], out["truncated"], info

    def render(self):
        if self.render_mode == "rgb_array":
            return tuple(self._batch.frames())
        return None

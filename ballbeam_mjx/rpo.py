"""RPO (Rahman and Xue 2022) from Brax's PPO parts, in a pure, jitted loop of our own.

Brax's networks (``ppo.networks``), PPO loss and GAE (``ppo.losses``), observation
normalisation (``acme.running_statistics``) and gradient step (``training.gradients``)
are used as they are. The loop is ours because (a) ``brax...ppo.train.train`` calls
``jax.device_put_replicated``, gone in jax >= 0.10, (b) the paper's setting needs fresh
random resets (Brax's AutoResetWrapper replays each env's first state) and a curriculum
of e_goal by training progress, and (c) the whole training is one pure function of a key
that ``jax.vmap`` runs over seeds: five seeds train in one program.

RPO differs from PPO in one place: in the update, the Gaussian mean of the stored action's
log-probability is shifted by z ~ U(-alpha, alpha) (``rpo_network``). Rollouts sample from
the unperturbed policy. alpha = 0 is exactly Brax's PPO loss.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import Any, Callable, NamedTuple, Optional

import flax.struct
import jax
import jax.numpy as jnp
import optax
from brax.training import distribution, gradients, networks as brax_networks, types
from brax.training.acme import running_statistics, specs
from brax.training.agents.ppo import losses as ppo_losses
from brax.training.agents.ppo import networks as ppo_networks

from . import randomize, sensing
from .config import ConfigError
from .control.base import Controller
from .env import BallBeamEnv, EnvState, check_failure_dominates


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """RPO hyperparameters; experiments/presets.py holds the CPU, GPU and smoke sizes."""

    num_envs: int = 4096
    unroll_length: int = 32
    num_minibatches: int = 16
    num_epochs: int = 4
    total_env_steps: int = 20_000_000  # per seed (a 2-seed probe on an H200 reached SR 100% by 12M)
    learning_rate: float = 3e-4
    # None: a constant rate; else linear from learning_rate to this over the whole budget
    # (every gradient step of num_iterations)
    learning_rate_end: Optional[float] = None
    max_grad_norm: float = 1.0
    discounting: float = 0.99
    gae_lambda: float = 0.95
    clipping_epsilon: float = 0.2
    entropy_cost: float = 1e-3
    vf_coefficient: float = 0.5
    reward_scaling: float = 0.1
    rpo_alpha: float = 0.5
    init_noise_std: float = 0.3  # initial std of the pre-tanh Gaussian
    hidden: tuple[int, ...] = (256, 256)
    num_seeds: int = 5
    seed: int = 0
    iterations_per_call: int = 10  # iterations per jitted call = per progress line
    eval_episodes: int = 256  # quick evaluation at each progress line
    curriculum: Optional[tuple[tuple[float, float], ...]] = None  # ((progress, e_goal), ...)
    checkpoint_every: int = 5  # calls
    # Actor heads the networks carry: ("mlp",) alone, or with "linear" (a linear map of the
    # actor inputs, clipped: an RL-tuned incremental PID); each run picks one (its flag).
    actors: tuple[str, ...] = ("mlp",)
    # Sensing in training (Table V); the defaults keep the clean, exact observation.
    obs_noise: Optional[tuple[float, float]] = None  # per-episode scale ~ U[lo, hi] x NOISE_STD
    # (Tf, Te): the actor reads e, e', e'' through the filter of PID's information
    # (sensing.filtered_obs) in training and evaluation; None: the measured ones
    obs_filter: Optional[tuple[float, float]] = None
    history: int = 0  # frames the actor's input stacks (the variants' most; 0: no stack)
    randomize: tuple = ()  # ((physics field, low, high) scales, ...), drawn per episode
    plants: int = 64  # the bank of randomised plants (randomize.make_bank)
    plant_seed: int = 0

    @property
    def sensed(self) -> bool:
        """Training through the sensors (noise, a frame stack or randomised plants)."""
        return (self.obs_noise is not None or self.history > 0 or bool(self.randomize)
                or self.obs_filter is not None)

    @property
    def steps_per_iteration(self) -> int:
        return self.num_envs * self.unroll_length

    @property
    def num_calls(self) -> int:
        """Jitted calls of ``iterations_per_call`` iterations; at least total_env_steps."""
        per_call = self.iterations_per_call * self.steps_per_iteration
        return max(1, math.ceil(self.total_env_steps / per_call))

    @property
    def seeds(self) -> list[int]:
        """The runs' seeds: ``seed`` and the ``num_seeds - 1`` after it."""
        return [self.seed + i for i in range(self.num_seeds)]

    @property
    def num_iterations(self) -> int:
        return self.num_calls * self.iterations_per_call

    def validate(self) -> "TrainConfig":
        for name in ("num_envs", "unroll_length", "num_minibatches", "num_epochs",
                     "total_env_steps", "num_seeds", "iterations_per_call", "eval_episodes"):
            if getattr(self, name) < 1:
                raise ConfigError(f"train.{name} must be >= 1, got {getattr(self, name)}")
        if self.num_envs % self.num_minibatches:
            raise ConfigError("train.num_envs must be divisible by train.num_minibatches")
        if not self.learning_rate > 0 or (self.learning_rate_end is not None
                                          and self.learning_rate_end < 0):
            raise ConfigError("train.learning_rate must be positive and learning_rate_end >= 0")
        if self.rpo_alpha < 0:
            raise ConfigError(f"train.rpo_alpha must be >= 0, got {self.rpo_alpha}")
        if not self.init_noise_std > 0:
            raise ConfigError(f"train.init_noise_std must be positive, got {self.init_noise_std}")
        if self.obs_noise is not None and not (len(self.obs_noise) == 2
                                                and 0 <= self.obs_noise[0] <= self.obs_noise[1]):
            raise ConfigError(f"train.obs_noise must be (low, high) with 0 <= low <= high, got {self.obs_noise!r}")
        if self.obs_filter is not None and not (len(self.obs_filter) == 2
                                                 and min(self.obs_filter) >= 0):
            raise ConfigError(f"train.obs_filter must be (Tf, Te) >= 0 in s, got {self.obs_filter!r}")
        if self.history < 0 or self.plants < 1:
            raise ConfigError(f"train.history must be >= 0 and train.plants >= 1, got "
                              f"{self.history} and {self.plants}")
        randomize.validate_ranges(self.randomize)
        if not self.actors or set(self.actors) - set(ACTORS):
            raise ConfigError(f"train.actors must be a non-empty subset of {ACTORS}, got {self.actors!r}")
        if self.curriculum is not None:
            for item in self.curriculum:
                if len(item) != 2 or not (0 <= item[0] <= 1) or not item[1] > 0:
                    raise ConfigError(f"train.curriculum entries are (progress in [0,1], e_goal > 0), got {item!r}")
        return self


ACTORS = ("mlp", "linear", "pid")
LINEAR_EDGE = 1.0 - 1e-4  # the clipped heads' edge, inside tanh's range (see with_actor_heads)
# The RL-PID head stores its log gains divided by this. Adam moves a parameter by about the
# learning rate per step, so at Table II's 10,240 steps of 3e-4 a log gain can move by up
# to about 30 instead of 3: every gain of the PID search's box (its widest log range is
# Kp's, log(1024 / 0.5) = 7.6) is within the optimiser's reach from any start in it.
PID_LOG_SCALE = 10.0


# ---- networks --------------------------------------------------------------------------
def make_networks(env: BallBeamEnv, cfg: TrainConfig) -> ppo_networks.PPONetworks:
    """Actor on the task's observation, critic on the full 8 (privileged), tanh actions.
    With more actors than the MLP in ``cfg.actors`` ("linear", "pid"), the policy carries
    every head and per-run flags pick one (:func:`with_actor_heads`)."""
    obs_size = {"state": (actor_size(env, cfg),), "privileged_state": (env.full_obs_size,)}
    nets = ppo_networks.make_ppo_networks(
        obs_size, 1, preprocess_observations_fn=running_statistics.normalize,
        policy_hidden_layer_sizes=cfg.hidden, value_hidden_layer_sizes=cfg.hidden,
        policy_obs_key="state", value_obs_key="privileged_state",
        distribution_type="tanh_normal")
    # Brax's tanh-normal std is softplus(raw) + 0.001 with raw ~ 0 at init; var_scale
    # sets the initial exploration so it does not swing the beam off at once.
    dist = distribution.NormalTanhDistribution(
        event_size=1, var_scale=cfg.init_noise_std / math.log(2.0))
    nets = nets.replace(parametric_action_distribution=dist)
    if set(cfg.actors) - {"mlp"}:
        task = env.cfg.task
        nets = nets.replace(policy_network=with_actor_heads(
            nets.policy_network, cfg.actors, actor_size(env, cfg), task.dt, task.a_max))
    return nets


def actor_size(env: BallBeamEnv, cfg: TrainConfig) -> int:
    """The actor's input size: the task's observation, times the frames of a stack."""
    return env.obs_size * max(1, cfg.history)


def actor_mask(obs_mask, history: int, frames=None):
    """The actor's mask over what it is shown: ``obs_mask`` (8,) for one observation, or
    with a ``history`` of K frames a (K, 8) mask that also hides frames >= ``frames``
    (traced: runs with and without memory train side by side)."""
    if history == 0:
        return obs_mask
    frames = history if frames is None else frames
    shown = (jnp.arange(history) < frames).astype(jnp.float32)
    return shown[:, None] * obs_mask[None, :]


def actor_input(seen, mask, obs_idx):
    """The actor's input from what it is shown: one observation (8,) with a mask (8,), or
    the frame stack (K, 8), newest first, with a mask (K, 8), frames concatenated."""
    if mask.ndim == 1:
        return (seen * mask)[obs_idx]
    return (seen * mask)[:, obs_idx].reshape(-1)


def pid_gains(log_params) -> jnp.ndarray:
    """(Kp, Ti, Td) of the RL-PID head's parameters (log gains over PID_LOG_SCALE)."""
    return jnp.exp(PID_LOG_SCALE * log_params)


def pid_increment(gains, x, dt: float):
    """The incremental PID law on x = [e, e', e'', ...]: Kp e' + Kp dt / Ti e + Kp Td / dt e''
    (control/pid.py's increment, on the observation's differences)."""
    kp, ti, td = gains[0], gains[1], gains[2]
    return kp * x[..., 1] + kp * dt / ti * x[..., 0] + kp * td / dt * x[..., 2]


def with_actor_heads(mlp: brax_networks.FeedForwardNetwork, actors: tuple[str, ...],
                     obs_size: int, dt: float, a_max: float):
    """The MLP policy plus the heads of ``actors`` beside it, each with a flag (0/1, never
    trained) that picks it per run, so MLP, linear and PID actors train side by side in one
    vmapped program. The unused heads get zero gradients and do not move.

    "linear": u = w . x_hat + b on the normalised actor inputs x_hat (affine in the raw
    inputs, since the normaliser is); "pid": u = the incremental PID law on the raw
    [e, e', e''] with gains exp(PID_LOG_SCALE * params) over a_max. Either head's Gaussian
    mean is atanh(clip(u, +-LINEAR_EDGE)): after the tanh of the shared tanh-normal
    distribution its deterministic action is a_max clip(u, +-1), the incremental PID's law
    and saturation. Its exploration scale is one learned number, as the MLP's starts.
    The flags are ``use_linear`` and ``use_pid`` (the keys policy files have held since
    the linear head)."""

    def init(key):
        params = {"mlp": mlp.init(key)}
        if "linear" in actors:
            params.update(use_linear=jnp.zeros((), jnp.float32),
                          linear={"w": jnp.zeros((obs_size, 1), jnp.float32),
                                  "b": jnp.zeros((1,), jnp.float32),
                                  "scale": jnp.zeros((1,), jnp.float32)})
        if "pid" in actors:
            params.update(use_pid=jnp.zeros((), jnp.float32),
                          pid={"log_gains": jnp.zeros((3,), jnp.float32),
                               "scale": jnp.zeros((1,), jnp.float32)})
        return params

    def clipped(u, scale):
        u = jnp.clip(u, -LINEAR_EDGE, LINEAR_EDGE)
        return jnp.concatenate([jnp.arctanh(u), jnp.broadcast_to(scale, u.shape)], -1)

    def apply(normalizer_params, params, obs):
        out = mlp.apply(normalizer_params, params["mlp"], obs)
        if "linear" in params:
            lin = params["linear"]
            x = running_statistics.normalize(
                obs["state"], brax_networks.normalizer_select(normalizer_params, "state"))
            flag = jax.lax.stop_gradient(params["use_linear"])
            out = flag * clipped(x @ lin["w"] + lin["b"], lin["scale"]) + (1.0 - flag) * out
        if "pid" in params:
            head = params["pid"]
            u = pid_increment(pid_gains(head["log_gains"]), obs["state"], dt)[..., None] / a_max
            flag = jax.lax.stop_gradient(params["use_pid"])
            out = flag * clipped(u, head["scale"]) + (1.0 - flag) * out
        return out

    return brax_networks.FeedForwardNetwork(init=init, apply=apply)


def learned_pid(params, dt: float, a_max: float) -> dict:
    """The linear head as incremental-PID gains and a bias: with raw coefficients c on
    [e, e', e''] (w over the normaliser's std, times a_max), a = c_e e + c_de e' + c_dde e''
    + bias, so Kp = c_de, Ti = Kp dt / c_e, Td = c_dde dt / Kp (control/pid.py's law); the
    bias (m/s per step, a_max (b - w . mean / std)) is what the PID law lacks. ``params``:
    one run's (normalizer, policy params, mask) on PID's inputs."""
    normalizer, policy, _ = params
    w = policy["linear"]["w"][:, 0] / normalizer.std["state"]
    c = [float(x) for x in a_max * w]
    bias = float(a_max * (policy["linear"]["b"][0] - jnp.sum(w * normalizer.mean["state"])))
    kp = c[1]
    ratio = lambda num, den: num / den if den != 0 else float("inf")
    return {"kp": kp, "ti": ratio(kp * dt, c[0]), "td": ratio(c[2] * dt, kp), "bias": bias}


def learned_gains(params, actor: str, dt: float, a_max: float) -> dict:
    """A run's learned incremental-PID gains: the linear head's (with its bias,
    :func:`learned_pid`) or the RL-PID head's own (Kp, Ti, Td); {} for the MLP."""
    if actor == "linear":
        return learned_pid(params, dt, a_max)
    if actor == "pid":
        kp, ti, td = (float(g) for g in pid_gains(params[1]["pid"]["log_gains"]))
        return {"kp": kp, "ti": ti, "td": td}
    return {}


def observation(state: EnvState, seen=None) -> dict:
    """The networks' inputs: the actor's (the env's, or ``seen``: through the sensors),
    the critic's (the true full 8, privileged)."""
    return {"state": state.obs if seen is None else seen, "privileged_state": state.full_obs}


def rpo_network(nets: ppo_networks.PPONetworks, alpha: float, key) -> ppo_networks.PPONetworks:
    """The same networks, with the policy mean shifted by z ~ U(-alpha, alpha) (RPO)."""
    apply = nets.policy_network.apply

    def perturbed(normalizer_params, policy_params, obs):
        logits = apply(normalizer_params, policy_params, obs)
        loc, scale = jnp.split(logits, 2, axis=-1)
        z = jax.random.uniform(key, loc.shape, minval=-alpha, maxval=alpha)
        return jnp.concatenate([loc + z, scale], axis=-1)

    return nets.replace(policy_network=brax_networks.FeedForwardNetwork(
        init=nets.policy_network.init, apply=perturbed))


def rpo_loss(params, normalizer_params, data: types.Transition, key, nets, cfg: TrainConfig):
    """Brax's PPO loss on the RPO-perturbed policy; identical to PPO when alpha = 0."""
    nets_rpo = rpo_network(nets, cfg.rpo_alpha, jax.random.fold_in(key, 7))
    return ppo_losses.compute_ppo_loss(
        params, normalizer_params, data, key, nets_rpo,
        entropy_cost=cfg.entropy_cost, discounting=cfg.discounting,
        reward_scaling=cfg.reward_scaling, gae_lambda=cfg.gae_lambda,
        clipping_epsilon=cfg.clipping_epsilon, normalize_advantage=True,
        vf_coefficient=cfg.vf_coefficient)


def make_optimizer(cfg: TrainConfig):
    """Adam after global-norm clipping; the rate constant, or decaying linearly to
    ``learning_rate_end`` by the budget's last gradient step."""
    lr = cfg.learning_rate
    if cfg.learning_rate_end is not None:
        lr = optax.linear_schedule(cfg.learning_rate, cfg.learning_rate_end,
                                   cfg.num_iterations * cfg.num_epochs * cfg.num_minibatches)
    return optax.chain(optax.clip_by_global_norm(cfg.max_grad_norm), optax.adam(lr))


# ---- the policy as a Controller (same rollout/metrics as PID) ---------------------------
def make_policy_controller(env: BallBeamEnv, nets: ppo_networks.PPONetworks,
                           obs_filter: Optional[tuple[float, float]] = None) -> Controller:
    """params = (normalizer_params, policy_params, actor mask); action = a_max * tanh(mean).
    The mask (ones, or a subset's 0/1 over the full 8) is the one the policy trained with;
    a (K, 8) mask is a policy with memory: the controller keeps the last K observations it
    was given (sensing.push, as training's sensors do), the first one in every frame. A
    policy trained through the filter (``obs_filter`` = (Tf, Te), TrainConfig.obs_filter)
    reads what it is given through it too (sensing.filtered_obs, ahead of the frames).
    The state is (filter state or (), frames or 0)."""
    obs_idx, a_max, dt = env.obs_idx, env.cfg.task.a_max, env.cfg.task.dt
    dist = nets.parametric_action_distribution

    def init(params, full_obs):
        frames = (jnp.zeros((), jnp.float32) if params[2].ndim == 1
                  else sensing.initial_frames(full_obs, params[2].shape[0]))
        return (() if obs_filter is None else sensing.filter_init(full_obs[0])), frames

    def act(params, cstate, full_obs):
        filt, frames = cstate
        full_obs = jnp.asarray(full_obs, jnp.float32)
        if obs_filter is not None:
            full_obs, filt = sensing.filtered_obs(filt, full_obs, *obs_filter, dt)
        if params[2].ndim == 2:
            frames = sensing.push(frames, full_obs)
        seen = full_obs if params[2].ndim == 1 else frames
        obs = {"state": actor_input(seen, params[2], obs_idx), "privileged_state": full_obs}
        logits = nets.policy_network.apply(params[0], params[1], obs)
        return a_max * dist.mode(logits)[0], (filt, frames)

    def retarget(params, cstate, shift):
        """A goal switch moves the remembered e's too (bumpless, as sensing.shift_goal)."""
        filt, frames = cstate
        if obs_filter is not None:
            filt = filt.replace(ef=filt.ef + shift)
        return filt, (frames if params[2].ndim == 1 else frames.at[:, 0].add(shift))

    return Controller(name="rl", init=init, act=act, retarget=retarget)


# ---- training state and one iteration -----------------------------------------------------
@flax.struct.dataclass
class TrainState:
    params: ppo_losses.PPONetworkParams
    opt_state: Any
    normalizer: running_statistics.RunningStatisticsState
    env_state: EnvState  # batched over num_envs
    sensed: Any  # Sensed (batched over num_envs) when training through sensors, else None
    actor_mask: jnp.ndarray  # (8,) or (K, 8): what the actor is shown (actor_mask)
    ep_return: jnp.ndarray  # running return of each env's current episode
    key: jnp.ndarray
    iteration: jnp.ndarray  # int32
    env_steps: jnp.ndarray  # float32 (int32 overflows past 2^31 on long runs)


def curriculum_e_goal(cfg: TrainConfig, default: float, progress):
    """e_goal of the phase that ``progress`` in [0, 1] has reached."""
    if cfg.curriculum is None:
        return jnp.float32(default)
    e_goal = jnp.float32(cfg.curriculum[0][1])
    for start, value in cfg.curriculum[1:]:
        e_goal = jnp.where(progress >= start, jnp.float32(value), e_goal)
    return e_goal


@flax.struct.dataclass
class Sensed:
    """Per env, when training through the sensors: their state, this episode's noise
    scale and plant (an index into the bank), and what the actor is shown now."""

    sensors: sensing.SensorState
    noise: jnp.ndarray
    plant: jnp.ndarray  # int32
    obs: jnp.ndarray  # the actor's input (actor_input of what the sensors show)


def _rows_where(cond, a, b):
    """Per env (leading axis), a where ``cond`` else b, over whole pytrees."""
    return jax.tree_util.tree_map(
        lambda x, y: jnp.where(jnp.reshape(cond, cond.shape + (1,) * (y.ndim - 1)), x, y), a, b)


class Trainer(NamedTuple):
    nets: ppo_networks.PPONetworks
    init: Callable  # key -> TrainState
    iterate: Callable  # TrainState -> (TrainState, metrics): one collect-and-update iteration


class BatchEnv(NamedTuple):
    """A training run's num_envs episodes as pure functions (:func:`make_batch_env`)."""

    fresh: Callable  # (key, e_goal, v_max, obs_mask, actor mask) -> (EnvState, Sensed or None)
    step: Callable  # (states, actions, plant indices or None) -> EnvState
    sense: Callable  # (Sensed, true full observations, actor mask) -> Sensed


def make_batch_env(env: BallBeamEnv, cfg: TrainConfig) -> BatchEnv:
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
            obs_mask=jnp.broadcast_to(jnp.asarray(obs_mask, jnp.float32), (n, 8)))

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


def make_trainer(env: BallBeamEnv, cfg: TrainConfig) -> Trainer:
    """The pure functions of one seed's training (vmap them over seeds)."""
    cfg.validate()
    check_failure_dominates(env.cfg.reward, cfg.discounting)
    nets = make_networks(env, cfg)
    dist = nets.parametric_action_distribution
    optimizer = make_optimizer(cfg)
    a_max = env.cfg.task.a_max
    episode_steps = env.cfg.task.episode_steps
    e_goal_default = env.cfg.task.e_goal
    n_iter = cfg.num_iterations
    update = gradients.gradient_update_fn(
        functools.partial(rpo_loss, nets=nets, cfg=cfg), optimizer, pmap_axis_name=None,
        has_aux=True)
    batch = make_batch_env(env, cfg)
    fresh, v_step, sense = batch.fresh, batch.step, batch.sense

    def init(key, v_max=None, obs_mask=None, actor=None, frames=None,
             pid_log_gains=None) -> TrainState:
        """A fresh learner; ``v_max`` (traced; inf = no cap) defaults to the env's cap,
        ``obs_mask`` (traced, (8,)) to all ones, ``actor`` (traced index into cfg.actors)
        to the first, ``frames`` (traced, with a frame stack) to all of the stack's,
        ``pid_log_gains`` (traced log (Kp, Ti, Td), with a PID head) to gains of 1."""
        v_max = jnp.asarray(env.v_max if v_max is None else v_max, jnp.float32)
        obs_mask = jnp.ones(8, jnp.float32) if obs_mask is None else obs_mask
        k_pol, k_val, k_env, key = jax.random.split(key, 4)
        policy = nets.policy_network.init(k_pol)
        actor = jnp.asarray(0 if actor is None else actor, jnp.int32)
        for name in ("linear", "pid"):
            if name in cfg.actors:
                policy[f"use_{name}"] = (actor == cfg.actors.index(name)).astype(jnp.float32)
        if "pid" in cfg.actors and pid_log_gains is not None:
            log_params = jnp.asarray(pid_log_gains, jnp.float32) / PID_LOG_SCALE
            policy["pid"] = dict(policy["pid"], log_gains=log_params)
        params = ppo_losses.PPONetworkParams(policy=policy, value=nets.value_network.init(k_val))
        obs_spec = {"state": specs.Array((actor_size(env, cfg),), jnp.dtype("float32")),
                    "privileged_state": specs.Array((env.full_obs_size,), jnp.dtype("float32"))}
        e_goal = curriculum_e_goal(cfg, e_goal_default, 0.0)
        mask = actor_mask(obs_mask, cfg.history, frames)
        env_state, sensed = fresh(k_env, e_goal, v_max, obs_mask, mask)
        # std_eps is a Python float in brax: a weak-typed leaf, which a restored
        # checkpoint cannot reproduce (a resumed run would compile the program again).
        normalizer = running_statistics.init_state(obs_spec)
        normalizer = normalizer.replace(std_eps=jnp.asarray(normalizer.std_eps, jnp.float32))
        return TrainState(
            params=params, opt_state=optimizer.init(params),
            normalizer=normalizer, env_state=env_state, sensed=sensed, actor_mask=mask,
            ep_return=jnp.zeros(cfg.num_envs, jnp.float32), key=key,
            iteration=jnp.zeros((), jnp.int32), env_steps=jnp.zeros((), jnp.float32))

    def env_step(carry, _):
        state, sensed, ep_return, key, normalizer, policy_params, e_goal, mask = carry
        key, k_act, k_reset = jax.random.split(key, 3)
        seen = None if sensed is None else sensed.obs
        obs = observation(state, seen)
        logits = nets.policy_network.apply(normalizer, policy_params, obs)
        raw = dist.sample_no_postprocessing(logits, k_act)
        log_prob = dist.log_prob(logits, raw)
        action = dist.postprocess(raw)
        nxt = v_step(state, a_max * action[:, 0], None if sensed is None else sensed.plant)
        truncation = (nxt.t >= episode_steps) & ~nxt.done
        finished = nxt.done | truncation
        ep_return = ep_return + nxt.reward
        transition = types.Transition(
            observation=obs, action=raw, reward=nxt.reward,
            # next_observation feeds only the critic's bootstrap (the privileged part)
            discount=1.0 - nxt.done.astype(jnp.float32), next_observation=observation(nxt, seen),
            extras={"policy_extras": {"log_prob": log_prob, "raw_action": raw,
                                      "distribution_params": logits},
                    "state_extras": {"truncation": truncation.astype(jnp.float32)}})
        stats = {"ret_sum": jnp.sum(jnp.where(finished, ep_return, 0.0)),
                 "ep_count": jnp.sum(finished.astype(jnp.float32)),
                 "fail_count": jnp.sum(nxt.done.astype(jnp.float32)),
                 "reward": jnp.mean(nxt.reward)}
        new_state, new_sensed = fresh(k_reset, e_goal, state.v_max[0], state.obs_mask[0], mask)
        if sensed is not None:
            sensed = _rows_where(finished, new_sensed, sense(sensed, nxt.full_obs, mask))
        nxt = _rows_where(finished, new_state, nxt)
        ep_return = jnp.where(finished, 0.0, ep_return)
        return (nxt, sensed, ep_return, key, normalizer, policy_params, e_goal, mask), (transition, stats)

    def sgd(carry, _, data):
        opt_state, params, key, normalizer = carry
        key, k_perm, k_mb = jax.random.split(key, 3)
        perm = jax.random.permutation(k_perm, cfg.num_envs)
        shuffled = jax.tree_util.tree_map(
            lambda x: jnp.reshape(x[perm], (cfg.num_minibatches, -1) + x.shape[1:]), data)

        def minibatch(c, mb):
            opt_state, params, key = c
            key, k = jax.random.split(key)
            (_, metrics), params, opt_state = update(params, normalizer, mb, k,
                                                     optimizer_state=opt_state)
            return (opt_state, params, key), metrics

        (opt_state, params, _), metrics = jax.lax.scan(
            minibatch, (opt_state, params, k_mb), shuffled)
        return (opt_state, params, key, normalizer), metrics

    def iterate(ts: TrainState):
        progress = ts.iteration.astype(jnp.float32) / n_iter
        e_goal = curriculum_e_goal(cfg, e_goal_default, progress)
        key, k_unroll, k_sgd = jax.random.split(ts.key, 3)
        carry = (ts.env_state, ts.sensed, ts.ep_return, k_unroll, ts.normalizer, ts.params.policy,
                 e_goal, ts.actor_mask)
        (env_state, sensed, ep_return, *_), (data, stats) = jax.lax.scan(
            env_step, carry, None, length=cfg.unroll_length)
        normalizer = running_statistics.update(ts.normalizer, data.observation)
        data = jax.tree_util.tree_map(lambda x: jnp.swapaxes(x, 0, 1), data)  # [envs, T]
        (opt_state, params, _, _), losses = jax.lax.scan(
            functools.partial(sgd, data=data), (ts.opt_state, ts.params, k_sgd, normalizer),
            None, length=cfg.num_epochs)
        ep_count = jnp.sum(stats["ep_count"])
        metrics = {
            "reward_per_step": jnp.mean(stats["reward"]),
            "episode_return": jnp.sum(stats["ret_sum"]) / jnp.maximum(ep_count, 1.0),
            "episodes": ep_count,
            "failure_rate": jnp.sum(stats["fail_count"]) / jnp.maximum(ep_count, 1.0),
            "e_goal": e_goal,
            **{k: jnp.mean(v) for k, v in losses.items()
               if k in ("total_loss", "policy_loss", "v_loss", "entropy_loss", "policy_dist_mean_std")},
        }
        ts = TrainState(params=params, opt_state=opt_state, normalizer=normalizer,
                        env_state=env_state, sensed=sensed, actor_mask=ts.actor_mask,
                        ep_return=ep_return, key=key,
                        iteration=ts.iteration + 1,
                        env_steps=ts.env_steps + jnp.float32(cfg.steps_per_iteration))
        return ts, metrics

    return Trainer(nets=nets, init=init, iterate=iterate)


def train(env: BallBeamEnv, cfg: TrainConfig, key):
    """The whole training as one pure function of a key: (policy params, metrics per iteration).

    ``jax.vmap(lambda k: train(env, cfg, k))(keys)`` trains several seeds in one program.
    """
    t = make_trainer(env, cfg)
    ts, metrics = jax.lax.scan(lambda s, _: t.iterate(s), t.init(key), None,
                               length=cfg.num_iterations)
    return policy_params(ts), metrics


def policy_params(ts: TrainState):
    """What the policy controller needs: (normalizer params, policy params, actor mask)."""
    return (ts.normalizer, ts.params.policy, ts.actor_mask)


def seed_keys(cfg: TrainConfig):
    return jax.vmap(jax.random.PRNGKey)(jnp.asarray(cfg.seeds))

"""RPO (Rahman and Xue 2022) from Brax's PPO parts, in a pure, jitted loop of our own.

Brax's networks (``ppo.networks``), PPO loss and GAE (``ppo.losses``), observation
normalisation (``acme.running_statistics``) and gradient step (``training.gradients``)
are used as they are. The loop is ours because (a) ``brax...ppo.train.train`` calls
``jax.device_put_replicated``, gone in jax >= 0.10 (it runs there only through the
replacement brax_env installs), (b) the paper's setting needs fresh
random resets (Brax's AutoResetWrapper replays each env's first state) and a curriculum
of e_goal by training progress, and (c) the whole training is one pure function of a key
that ``jax.vmap`` runs over seeds: five seeds train in one program.

RPO differs from PPO in one place: in the update, the Gaussian mean of the stored action's
log-probability is shifted by z ~ U(-alpha, alpha) (``rpo_network``). Rollouts sample from
the unperturbed policy. alpha = 0 is exactly Brax's PPO loss.

Read top to bottom: the config; the networks (the one factory, :func:`network_factory`,
that stock Brax PPO and the export use too, and the extra actor heads); the policy as a
Controller; RPO's loss; the training state and its start; the rollout (one unroll of every
env); the update (epochs x minibatches of SGD); one iteration; :func:`make_trainer` and
:func:`train`. Every piece is a module-level function of its static parts (config,
networks, the batch env: bound by make_trainer) and of pytrees. The batch of episodes
(resets, sensors, plants) is batch_env.py's.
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

from . import cpu_dense, randomize, sensing
from .batch_env import BatchEnv, actor_mask, actor_size, make_batch_env, rows_where
from .config import ConfigError, TaskConfig
from .control import pid
from .control.base import Controller
from .env import BallBeamEnv, EnvState, check_failure_dominates
from .observation import IDX, PID, SIZE, actor_input


# ---- config ------------------------------------------------------------------------------
@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """RPO hyperparameters; experiments/presets.py holds the CPU, GPU and smoke sizes."""

    num_envs: int = 4096  # parallel envs (episodes) per seed
    unroll_length: int = 32  # steps of every env per iteration (one unroll)
    num_minibatches: int = 16  # minibatches (gradient steps) per epoch, split by env
    num_epochs: int = 4  # passes of SGD over each iteration's unrolls
    total_env_steps: int = 20_000_000  # per seed (a 2-seed probe on an H200 reached SR 100% by 12M)
    learning_rate: float = 3e-4  # Adam's (its start, with learning_rate_end)
    # None: a constant rate; else linear from learning_rate to this over the whole budget
    # (every gradient step of num_iterations)
    learning_rate_end: Optional[float] = None
    max_grad_norm: float = 1.0  # global-norm gradient clip
    discounting: float = 0.99  # gamma
    gae_lambda: float = 0.95  # GAE's lambda
    clipping_epsilon: float = 0.2  # PPO's ratio clip (and the clip fraction's bound)
    entropy_cost: float = 1e-3  # weight of the entropy bonus in the loss
    vf_coefficient: float = 0.5  # weight of the value loss
    reward_scaling: float = 0.1  # rewards times this in the loss
    rpo_alpha: float = 0.5  # RPO's mean perturbation z ~ U(-alpha, alpha); 0: PPO
    init_noise_std: float = 0.3  # initial std of the pre-tanh Gaussian
    hidden: tuple[int, ...] = (256, 256)  # actor and critic MLP widths
    num_seeds: int = 5  # seeds, trained side by side (vmapped)
    seed: int = 0  # the first seed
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
    plant_seed: int = 0  # the seed of the plant bank's draw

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
LINEAR_EDGE = 1.0 - 1e-4  # the linear head's clip, inside tanh's range (see with_actor_heads)
# The RL-PID head stores its log gains divided by this. Adam moves a parameter by about the
# learning rate per step, so at Table II's 10,240 steps of 3e-4 a log gain can move by up
# to about 30 instead of 3: every gain of the PID search's box (its widest log range is
# Kp's, log(1024 / 0.5) = 7.6) is within the optimiser's reach from any start in it.
PID_LOG_SCALE = 10.0


# ---- networks --------------------------------------------------------------------------
ACTIVATION = "swish"  # the MLPs' (Brax's default); export.py writes the same law


def network_factory(cfg: TrainConfig) -> Callable:
    """The one builder of this project's actor-critic, as stock ``ppo.train``'s
    ``network_factory`` (observation_size, action_size, preprocess_observations_fn): actor
    on "state", critic on "privileged_state", ``cfg.hidden`` MLPs, tanh-normal actions. RPO's networks
    (:func:`make_networks`), stock Brax PPO's (experiments/brax_ppo.py) and so every policy
    file and its export (policy.py, export.py) come from here, so the two trainers' policies
    load and export alike.

    Brax's tanh-normal std is softplus(raw) + 0.001 with raw ~ 0 at init; var_scale sets
    the initial std to ``cfg.init_noise_std``, so exploration does not swing the beam off
    at once."""

    def make(observation_size, action_size, preprocess_observations_fn):
        nets = ppo_networks.make_ppo_networks(
            observation_size, action_size, preprocess_observations_fn=preprocess_observations_fn,
            policy_hidden_layer_sizes=cfg.hidden, value_hidden_layer_sizes=cfg.hidden,
            activation=getattr(jax.nn, ACTIVATION),
            policy_obs_key="state", value_obs_key="privileged_state",
            distribution_type="tanh_normal")
        dist = distribution.NormalTanhDistribution(
            event_size=action_size, var_scale=cfg.init_noise_std / math.log(2.0))
        nets = nets.replace(parametric_action_distribution=dist)
        return fast_dense_on_cpu(nets) if jax.default_backend() == "cpu" else nets

    return make


def fast_dense_on_cpu(nets: ppo_networks.PPONetworks) -> ppo_networks.PPONetworks:
    """The actor's and critic's dense layers through cpu_dense.matmul: the same networks
    and parameters, with a weight gradient XLA:CPU computes several times faster (the
    update's costliest dots on the CPU; cpu_dense.py says why)."""
    policy, value = nets.policy_network, nets.value_network
    return nets.replace(
        policy_network=dataclasses.replace(policy, apply=cpu_dense.apply_fast(policy.apply)),
        value_network=dataclasses.replace(value, apply=cpu_dense.apply_fast(value.apply)))


def make_networks(env: BallBeamEnv, cfg: TrainConfig) -> ppo_networks.PPONetworks:
    """RPO's networks: the factory's, the actor on the task's observation (a frame stack of
    it with memory), the critic on the whole vector (privileged), one action. With more actors
    than the MLP in ``cfg.actors`` ("linear", "pid"), the policy carries every head and
    per-run flags pick one (:func:`with_actor_heads`)."""
    obs_size = {"state": (actor_size(env, cfg),), "privileged_state": (SIZE,)}
    nets = network_factory(cfg)(obs_size, 1, running_statistics.normalize)
    if set(cfg.actors) - {"mlp"}:
        task = env.cfg.task
        nets = nets.replace(policy_network=with_actor_heads(
            nets.policy_network, cfg.actors, actor_size(env, cfg), task.dt, task.a_max))
    return nets


def pid_gains(log_params) -> jnp.ndarray:
    """(Kp, Ti, Td) of the RL-PID head's parameters (log gains over PID_LOG_SCALE)."""
    return jnp.exp(PID_LOG_SCALE * log_params)


def pid_increment(gains, x, dt: float):
    """The incremental PID law (control/pid.py's :func:`~ballbeam_mjx.control.pid.law`) of
    ``gains`` = (Kp, Ti, Td) on x = [e, e', e'', ...], the observation's differences."""
    # The actor's inputs start with PID's fields (every Subset of observation.py does).
    e, de, dde = (x[..., i] for i in range(PID.size))
    return pid.law(pid.PIDGains(kp=gains[0], ti=gains[1], td=gains[2]), e, de, dde, dt)


def pid_mean(u):
    """The RL-PID head's Gaussian mean for its law's output ``u`` (over a_max): ``u`` in
    pre-tanh units, unclipped, so the distribution's tanh saturates it smoothly and the
    gains keep a gradient, and the action its exploration, where the law saturates."""
    return u


def with_actor_heads(mlp: brax_networks.FeedForwardNetwork, actors: tuple[str, ...],
                     obs_size: int, dt: float, a_max: float):
    """The MLP policy plus the heads of ``actors`` beside it, each with a flag (0/1, never
    trained) that picks it per run, so MLP, linear and PID actors train side by side in one
    vmapped program. The unused heads get zero gradients and do not move.

    "linear": u = w . x_hat + b on the normalised actor inputs x_hat (affine in the raw
    inputs, since the normaliser is); its Gaussian mean is atanh(clip(u, +-LINEAR_EDGE)), so
    after the tanh of the shared tanh-normal distribution its deterministic action is
    a_max clip(u, +-1). "pid": u = the incremental PID law on the raw [e, e', e''] with
    gains exp(PID_LOG_SCALE * params) over a_max, and the mean is u itself in pre-tanh units
    (:func:`pid_mean`): the deterministic action is a_max tanh(u), the PID law with the
    distribution's tanh as its saturation. A clip there would pass no gradient to the gains
    wherever the law saturates (the searched PID does in most steps at caps 0.3 and 0.5) and
    would put the mean near atanh(LINEAR_EDGE) = 4.95, where a std of 0.3 explores nothing.
    Each head's exploration scale is one learned number, as the MLP's starts.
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
            logits = jnp.concatenate([pid_mean(u), jnp.broadcast_to(head["scale"], u.shape)], -1)
            out = flag * logits + (1.0 - flag) * out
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


# ---- the policy as a Controller (same rollout/metrics as PID) ---------------------------
def make_policy_controller(env: BallBeamEnv, nets: ppo_networks.PPONetworks,
                           obs_filter: Optional[tuple[float, float]] = None) -> Controller:
    """params = (normalizer_params, policy_params, actor mask); action = a_max * tanh(mean).
    The mask (its subset's 0/1 over the vector) is the one the policy trained with;
    a [K, SIZE] mask is a policy with memory: the controller keeps the last K observations it
    was given (sensing.push, as training's sensors do), the first one in every frame. A
    policy trained through the filter (``obs_filter`` = (Tf, Te), TrainConfig.obs_filter)
    reads what it is given through it too (sensing.filtered_obs, ahead of the frames).
    The state is (filter state or (), frames or 0)."""
    obs_idx, a_max, dt = env.obs_idx, env.cfg.task.a_max, env.cfg.task.dt
    dist = nets.parametric_action_distribution

    def init(params, full_obs):
        frames = (jnp.zeros((), jnp.float32) if params[2].ndim == 1
                  else sensing.initial_frames(full_obs, params[2].shape[0]))
        return (() if obs_filter is None else sensing.filter_init(full_obs[IDX.e])), frames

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
        return filt, (frames if params[2].ndim == 1 else frames.at[:, IDX.e].add(shift))

    return Controller(name="rl", init=init, act=act, retarget=retarget)


# ---- RPO's loss ------------------------------------------------------------------------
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
    """Brax's PPO loss on the RPO-perturbed policy; identical to PPO when alpha = 0. Its
    metrics are Brax's and the PPO diagnostics (:func:`loss_diagnostics`)."""
    nets_rpo = rpo_network(nets, cfg.rpo_alpha, jax.random.fold_in(key, 7))
    loss, metrics = ppo_losses.compute_ppo_loss(
        params, normalizer_params, data, key, nets_rpo,
        entropy_cost=cfg.entropy_cost, discounting=cfg.discounting,
        reward_scaling=cfg.reward_scaling, gae_lambda=cfg.gae_lambda,
        clipping_epsilon=cfg.clipping_epsilon, normalize_advantage=True,
        vf_coefficient=cfg.vf_coefficient)
    return loss, {**metrics, **loss_diagnostics(params, normalizer_params, data, nets_rpo, cfg)}


# ---- PPO diagnostics: read-only metrics of the update --------------------------------------
DIAGNOSTICS = ("approx_kl", "clip_fraction", "explained_variance")


def explained_variance(values, returns):
    """1 - Var[returns - values] / Var[returns] (CleanRL's): 1 for a value function that
    predicts the returns, 0 for one no better than their mean, below 0 for worse; NaN
    where the returns do not vary."""
    var = jnp.var(returns)
    return jnp.where(var > 0, 1.0 - jnp.var(returns - values) / var, jnp.nan)


def ppo_diagnostics(log_ratio, values, returns, clipping_epsilon: float) -> dict:
    """CleanRL's diagnostics of a PPO minibatch from its log importance ratios, the value
    predictions and their targets: approximate KL ((ratio - 1) - log ratio, an unbiased,
    non-negative estimator of KL(old || new)), the share of ratios outside the clip
    (|ratio - 1| > epsilon) and the value function's explained variance."""
    ratio = jnp.exp(log_ratio)
    return {"approx_kl": jnp.mean((ratio - 1.0) - log_ratio),
            "clip_fraction": jnp.mean((jnp.abs(ratio - 1.0) > clipping_epsilon).astype(jnp.float32)),
            "explained_variance": explained_variance(values, returns)}


def loss_diagnostics(params, normalizer_params, data: types.Transition, nets_rpo, cfg: TrainConfig):
    """:func:`ppo_diagnostics` of what Brax's loss computes but does not return: the ratio
    of the (RPO-perturbed, as CleanRL's RPO) policy it clips, the critic's values and
    their GAE targets, recomputed as it does (time first) on stop-gradient parameters, so
    the gradient is the loss's alone and the training unchanged."""
    params = jax.lax.stop_gradient(params)
    data = jax.tree_util.tree_map(lambda x: jnp.swapaxes(x, 0, 1), data)
    extras, value = data.extras, nets_rpo.value_network.apply
    logits = nets_rpo.policy_network.apply(normalizer_params, params.policy, data.observation)
    log_ratio = (nets_rpo.parametric_action_distribution.log_prob(
        logits, extras["policy_extras"]["raw_action"]) - extras["policy_extras"]["log_prob"])
    values = value(normalizer_params, params.value, data.observation)
    last = jax.tree_util.tree_map(lambda x: x[-1], data.next_observation)
    truncation = extras["state_extras"]["truncation"]
    returns, _ = ppo_losses.compute_gae(
        truncation=truncation, termination=(1 - data.discount) * (1 - truncation),
        rewards=data.reward * cfg.reward_scaling, values=values,
        bootstrap_value=value(normalizer_params, params.value, last),
        lambda_=cfg.gae_lambda, discount=cfg.discounting)
    return ppo_diagnostics(log_ratio, values, returns, cfg.clipping_epsilon)


def make_optimizer(cfg: TrainConfig):
    """Adam after global-norm clipping; the rate constant, or decaying linearly to
    ``learning_rate_end`` by the budget's last gradient step."""
    lr = cfg.learning_rate
    if cfg.learning_rate_end is not None:
        lr = optax.linear_schedule(cfg.learning_rate, cfg.learning_rate_end,
                                   cfg.num_iterations * cfg.num_epochs * cfg.num_minibatches)
    return optax.chain(optax.clip_by_global_norm(cfg.max_grad_norm), optax.adam(lr))


# ---- the training state and its start ------------------------------------------------------
@flax.struct.dataclass
class TrainState:
    params: ppo_losses.PPONetworkParams
    opt_state: Any
    normalizer: running_statistics.RunningStatisticsState
    env_state: EnvState  # batched over num_envs
    sensed: Any  # batch_env.Sensed (batched over num_envs) when training through sensors, else None
    actor_mask: jnp.ndarray  # [SIZE] or [K, SIZE]: what the actor is shown (actor_mask)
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


def init_state(env: BallBeamEnv, cfg: TrainConfig, nets: ppo_networks.PPONetworks,
               optimizer, batch: BatchEnv, key, v_max=None, obs_mask=None, actor=None,
               frames=None, pid_log_gains=None) -> TrainState:
    """A fresh learner; ``v_max`` (traced; inf = no cap) defaults to the env's cap,
    ``obs_mask`` (traced, [SIZE]) to all ones, ``actor`` (traced index into cfg.actors)
    to the first, ``frames`` (traced, with a frame stack) to all of the stack's,
    ``pid_log_gains`` (traced log (Kp, Ti, Td), with a PID head) to gains of 1. Traced, so
    runs that differ in them (the ablations' conditions) start in one vmapped program."""
    v_max = jnp.asarray(env.v_max if v_max is None else v_max, jnp.float32)
    obs_mask = jnp.ones(SIZE, jnp.float32) if obs_mask is None else obs_mask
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
                "privileged_state": specs.Array((SIZE,), jnp.dtype("float32"))}
    e_goal = curriculum_e_goal(cfg, env.cfg.task.e_goal, 0.0)
    mask = actor_mask(obs_mask, cfg.history, frames)
    env_state, sensed = batch.fresh(k_env, e_goal, v_max, obs_mask, mask)
    # std_eps is a Python float in brax: a weak-typed leaf, which a restored
    # checkpoint cannot reproduce (a resumed run would compile the program again).
    normalizer = running_statistics.init_state(obs_spec)
    normalizer = normalizer.replace(std_eps=jnp.asarray(normalizer.std_eps, jnp.float32))
    return TrainState(
        params=params, opt_state=optimizer.init(params),
        normalizer=normalizer, env_state=env_state, sensed=sensed, actor_mask=mask,
        ep_return=jnp.zeros(cfg.num_envs, jnp.float32), key=key,
        iteration=jnp.zeros((), jnp.int32), env_steps=jnp.zeros((), jnp.float32))


# ---- the rollout: one unroll of every env ---------------------------------------------------
def observation(state: EnvState, seen=None) -> dict:
    """The networks' inputs: the actor's (the env's, or ``seen``: through the sensors),
    the critic's (the true whole vector, privileged)."""
    return {"state": state.obs if seen is None else seen, "privileged_state": state.full_obs}


def env_step(task: TaskConfig, nets: ppo_networks.PPONetworks, batch: BatchEnv, carry, _):
    """One step of every env with an action sampled from the unperturbed policy (RPO
    perturbs the update only): the transition Brax's loss reads, the episode statistics,
    and every finished episode (failed or truncated) replaced by a fresh random one."""
    state, sensed, ep_return, key, normalizer, policy_params, e_goal, mask = carry
    dist = nets.parametric_action_distribution
    key, k_act, k_reset = jax.random.split(key, 3)
    seen = None if sensed is None else sensed.obs
    obs = observation(state, seen)
    logits = nets.policy_network.apply(normalizer, policy_params, obs)
    raw = dist.sample_no_postprocessing(logits, k_act)
    log_prob = dist.log_prob(logits, raw)
    action = dist.postprocess(raw)
    nxt = batch.step(state, task.a_max * action[:, 0], None if sensed is None else sensed.plant)
    truncation = (nxt.t >= task.episode_steps) & ~nxt.done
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
    new_state, new_sensed = batch.fresh(k_reset, e_goal, state.v_max[0], state.obs_mask[0], mask)
    if sensed is not None:
        sensed = rows_where(finished, new_sensed, batch.sense(sensed, nxt.full_obs, mask))
    nxt = rows_where(finished, new_state, nxt)
    ep_return = jnp.where(finished, 0.0, ep_return)
    return (nxt, sensed, ep_return, key, normalizer, policy_params, e_goal, mask), (transition, stats)


def collect(cfg: TrainConfig, task: TaskConfig, nets: ppo_networks.PPONetworks,
            batch: BatchEnv, ts: TrainState, e_goal, key):
    """``cfg.unroll_length`` steps of every env from ``ts``'s episodes: (env states, Sensed,
    running returns after it; transitions and statistics [T, envs])."""
    carry = (ts.env_state, ts.sensed, ts.ep_return, key, ts.normalizer, ts.params.policy,
             e_goal, ts.actor_mask)
    (env_state, sensed, ep_return, *_), (data, stats) = jax.lax.scan(
        functools.partial(env_step, task, nets, batch), carry, None, length=cfg.unroll_length)
    return env_state, sensed, ep_return, data, stats


# ---- the update: epochs x minibatches of SGD on RPO's loss ----------------------------------
def minibatch_step(gradient_update: Callable, normalizer, carry, minibatch):
    """One gradient step of RPO's loss (:func:`rpo_loss`) on one minibatch of unrolls."""
    opt_state, params, key = carry
    key, k = jax.random.split(key)
    (_, metrics), params, opt_state = gradient_update(params, normalizer, minibatch, k,
                                                      optimizer_state=opt_state)
    return (opt_state, params, key), metrics


def sgd_epoch(cfg: TrainConfig, gradient_update: Callable, carry, _, data):
    """One pass over the unrolls ``data`` [envs, T]: shuffled by env, cut into
    ``cfg.num_minibatches`` minibatches, one gradient step each."""
    opt_state, params, key, normalizer = carry
    key, k_perm, k_mb = jax.random.split(key, 3)
    perm = jax.random.permutation(k_perm, cfg.num_envs)
    shuffled = jax.tree_util.tree_map(
        lambda x: jnp.reshape(x[perm], (cfg.num_minibatches, -1) + x.shape[1:]), data)
    (opt_state, params, _), metrics = jax.lax.scan(
        functools.partial(minibatch_step, gradient_update, normalizer), (opt_state, params, k_mb),
        shuffled)
    return (opt_state, params, key, normalizer), metrics


def update(cfg: TrainConfig, gradient_update: Callable, ts: TrainState, normalizer, data, key):
    """``cfg.num_epochs`` epochs of SGD on one unroll's ``data`` [envs, T], the observations
    normalised by ``normalizer`` (updated with this unroll): (opt state, params, losses)."""
    (opt_state, params, _, _), losses = jax.lax.scan(
        functools.partial(sgd_epoch, cfg, gradient_update, data=data),
        (ts.opt_state, ts.params, key, normalizer), None, length=cfg.num_epochs)
    return opt_state, params, losses


# ---- one iteration: collect, then update ----------------------------------------------------
LOSS_METRICS = ("total_loss", "policy_loss", "v_loss", "entropy_loss",
                "policy_dist_mean_std") + DIAGNOSTICS  # means over epochs x minibatches


def iterate(cfg: TrainConfig, task: TaskConfig, nets: ppo_networks.PPONetworks,
            batch: BatchEnv, gradient_update: Callable, ts: TrainState):
    """One iteration: the curriculum's e_goal at this progress, one unroll of every env,
    the normaliser updated with it, then the update. -> (next state, metrics)."""
    progress = ts.iteration.astype(jnp.float32) / cfg.num_iterations
    e_goal = curriculum_e_goal(cfg, task.e_goal, progress)
    key, k_unroll, k_sgd = jax.random.split(ts.key, 3)
    env_state, sensed, ep_return, data, stats = collect(cfg, task, nets, batch, ts, e_goal,
                                                        k_unroll)
    normalizer = running_statistics.update(ts.normalizer, data.observation)
    data = jax.tree_util.tree_map(lambda x: jnp.swapaxes(x, 0, 1), data)  # [envs, T]
    opt_state, params, losses = update(cfg, gradient_update, ts, normalizer, data, k_sgd)
    ep_count = jnp.sum(stats["ep_count"])
    metrics = {
        "reward_per_step": jnp.mean(stats["reward"]),
        "episode_return": jnp.sum(stats["ret_sum"]) / jnp.maximum(ep_count, 1.0),
        "episodes": ep_count,
        "failure_rate": jnp.sum(stats["fail_count"]) / jnp.maximum(ep_count, 1.0),
        "e_goal": e_goal,
        **{k: jnp.mean(v) for k, v in losses.items() if k in LOSS_METRICS},
    }
    ts = TrainState(params=params, opt_state=opt_state, normalizer=normalizer,
                    env_state=env_state, sensed=sensed, actor_mask=ts.actor_mask,
                    ep_return=ep_return, key=key, iteration=ts.iteration + 1,
                    env_steps=ts.env_steps + jnp.float32(cfg.steps_per_iteration))
    return ts, metrics


# ---- the trainer and the whole training -----------------------------------------------------
class Trainer(NamedTuple):
    nets: ppo_networks.PPONetworks
    init: Callable  # key -> TrainState (init_state's traced options after it)
    iterate: Callable  # TrainState -> (TrainState, metrics): one collect-and-update iteration


def make_trainer(env: BallBeamEnv, cfg: TrainConfig) -> Trainer:
    """The pure functions of one seed's training (vmap them over seeds): init_state and
    iterate with this env's and config's static parts bound (networks, optimiser, RPO's
    gradient step, the batch env)."""
    cfg.validate()
    check_failure_dominates(env.cfg.reward, cfg.discounting)
    nets = make_networks(env, cfg)
    optimizer = make_optimizer(cfg)
    gradient_update = gradients.gradient_update_fn(
        functools.partial(rpo_loss, nets=nets, cfg=cfg), optimizer, pmap_axis_name=None,
        has_aux=True)
    batch = make_batch_env(env, cfg)
    return Trainer(nets=nets,
                   init=functools.partial(init_state, env, cfg, nets, optimizer, batch),
                   iterate=functools.partial(iterate, cfg, env.cfg.task, nets, batch,
                                             gradient_update))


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

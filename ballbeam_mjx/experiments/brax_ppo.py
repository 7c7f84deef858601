"""``brax-ppo``: stock Brax PPO (``brax.training.agents.ppo.train.train``) on the Brax adapter,
evaluated on the project's protocol, as a Table I row "Brax PPO (stock), v_max 0.5".

What differs from the RL row (rpo.py): the trainer only. The networks are the same, from
the same function (``rpo.network_factory``: actor and critic on the whole observation vector,
256 x 256, tanh-normal with the same initial exploration std), and so are the
hyperparameters and the batch per iteration (4096 envs x 32 steps at Table I's budget).
What stock PPO does its own way: no RPO perturbation, Brax's AutoResetWrapper replays each
env's first initial state (num_envs fixed starts instead of fresh draws), and its
TrainingState is pmapped, so seeds cannot be vmapped together: each is its own ``ppo.train``
call, and on an accelerator the calls run side by side in threads (:func:`train_seeds`).

``jax.device_put_replicated``, which brax 0.14.2 calls, is gone in jax >= 0.10: the
replacement of brax_env.ensure_device_put_replicated stands in for it there (docs/tools.md).
If ``ppo.train`` fails all the same, the command stops with a ConfigError naming the error.
"""

from __future__ import annotations

import dataclasses
import math
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Optional

import jax
import jax.numpy as jnp
import numpy as np
from brax.training.agents.ppo import train as ppo_train

from .. import observation, results, rpo
from ..cap import VelocityCap
from ..brax_env import BraxBallBeam, ensure_device_put_replicated
from ..config import ConfigError, EnvConfig, EvalConfig, shown, to_dict
from ..control.base import Controller
from ..env import check_failure_dominates
from ..evaluate import evaluate, summarize
from ..policy import export_policy
from ..rpo import TrainConfig


# ---- the stock trainer's config ---------------------------------------------------------------
_RPO = TrainConfig()  # the RL row's hyperparameters, which stock PPO's row shares


@dataclasses.dataclass(frozen=True)
class BraxPPOConfig:
    """Arguments of stock ``ppo.train`` on the Brax adapter (per seed), its defaults those
    of rpo.TrainConfig (the RL row's: derived from it, not restated); experiments/presets.py
    holds its sizes.

    One training step collects ``batch_size * num_minibatches`` unrolls of ``unroll_length``
    steps; with batch_size * num_minibatches = num_envs that is one unroll per env, as in
    rpo.py's iteration."""

    # per seed: Table I's budget, the RL row's exact iterations x envs x unroll
    num_timesteps: int = _RPO.num_iterations * _RPO.steps_per_iteration
    num_envs: int = _RPO.num_envs  # parallel envs
    unroll_length: int = _RPO.unroll_length  # steps of each env per unroll
    # unrolls per minibatch: batch_size x num_minibatches = num_envs, one unroll per env
    batch_size: int = _RPO.num_envs // _RPO.num_minibatches
    num_minibatches: int = _RPO.num_minibatches  # gradient steps per pass over the batch
    num_updates_per_batch: int = _RPO.num_epochs  # passes (epochs) over each batch
    episode_length: Optional[int] = None  # None: the task's (5 s = 300 steps)
    learning_rate: float = _RPO.learning_rate  # Adam's, constant
    entropy_cost: float = _RPO.entropy_cost  # weight of the entropy bonus
    discounting: float = _RPO.discounting  # gamma
    gae_lambda: float = _RPO.gae_lambda  # GAE's lambda
    clipping_epsilon: float = _RPO.clipping_epsilon  # PPO's ratio clip
    reward_scaling: float = _RPO.reward_scaling  # rewards times this in the loss
    max_grad_norm: float = _RPO.max_grad_norm  # global-norm gradient clip
    init_noise_std: float = _RPO.init_noise_std  # initial std of the pre-tanh Gaussian
    hidden: tuple[int, ...] = _RPO.hidden  # actor and critic MLP widths
    # ppo.train's epochs (pmapped calls; it calls this num_evals - 1). One: its second call
    # compiles the epoch again (measured on the CPU: 38 s, the third call none), and the
    # training-metrics logger prints progress lines from inside the epoch anyway.
    num_epochs: int = 1
    num_seeds: int = _RPO.num_seeds  # seeds, each its own ppo.train call (train_seeds)
    seed: int = _RPO.seed  # the first seed

    @property
    def seeds(self) -> list[int]:
        return [self.seed + i for i in range(self.num_seeds)]

    @property
    def steps_per_training_step(self) -> int:
        return self.batch_size * self.num_minibatches * self.unroll_length

    @property
    def env_steps(self) -> int:
        """What ppo.train runs: whole training steps per epoch, at least num_timesteps."""
        per_epoch = math.ceil(self.num_timesteps / (self.num_epochs * self.steps_per_training_step))
        return self.num_epochs * per_epoch * self.steps_per_training_step

    def validate(self) -> "BraxPPOConfig":
        for name in ("num_timesteps", "num_envs", "unroll_length", "batch_size",
                     "num_minibatches", "num_updates_per_batch", "num_epochs", "num_seeds"):
            if getattr(self, name) < 1:
                raise ConfigError(f"train.{name} must be >= 1, got {getattr(self, name)}")
        if (self.batch_size * self.num_minibatches) % self.num_envs:
            raise ConfigError("train.batch_size * train.num_minibatches must be a multiple of "
                              "train.num_envs (ppo.train's rule)")
        if not self.init_noise_std > 0:
            raise ConfigError(f"train.init_noise_std must be positive, got {self.init_noise_std}")
        return self


def rpo_config(cfg: BraxPPOConfig) -> rpo.TrainConfig:
    """The RPO config of the same networks: ``ppo.train`` gets ``rpo.network_factory`` of it
    (the one factory of RPO's networks), and the export writes it into the policy file, so
    policy.load_policy rebuilds exactly the networks ppo.train trained."""
    return rpo.TrainConfig(hidden=cfg.hidden, init_noise_std=cfg.init_noise_std,
                           num_seeds=cfg.num_seeds, seed=cfg.seed)


def train_seed(benv: BraxBallBeam, cfg: BraxPPOConfig, seed: int, log=print):
    """Stock ``ppo.train`` on the adapter, unchanged: (make_policy, params, metrics, history).

    Brax's own evaluator is off (``run_evals=False``: the project's protocol evaluates the
    result); ``log_training_metrics`` reports the training episodes' reward terms instead.
    Any exception from ``ppo.train`` becomes a ConfigError with its first line."""
    ensure_device_put_replicated()  # brax 0.14.2 calls it; jax 0.10 removed it
    history: list[dict] = []
    t0 = time.time()

    def progress(step, metrics):
        row = {"env_steps": int(step), "wall_s": round(time.time() - t0, 2),
               **{k: float(np.mean(v)) for k, v in metrics.items()}}
        history.append(row)
        if "episode/sum_reward" in row:
            fail = max(0.0, -row.get("episode/r_failure", 0.0) / benv.env.cfg.reward.k5)
            log(f"seed {seed} steps {step:>11,}  ep return {row['episode/sum_reward']:8.2f}"
                f"  fail {100 * fail:5.1f}%  {row.get('episode/sps', 0.0):>9,.0f} steps/s")

    episode_length = cfg.episode_length or benv.env.cfg.task.episode_steps
    try:
        make_policy, params, metrics = ppo_train.train(
            benv, num_timesteps=cfg.num_timesteps, num_envs=cfg.num_envs,
            episode_length=episode_length, unroll_length=cfg.unroll_length,
            batch_size=cfg.batch_size, num_minibatches=cfg.num_minibatches,
            num_updates_per_batch=cfg.num_updates_per_batch, learning_rate=cfg.learning_rate,
            entropy_cost=cfg.entropy_cost, discounting=cfg.discounting,
            gae_lambda=cfg.gae_lambda, clipping_epsilon=cfg.clipping_epsilon,
            reward_scaling=cfg.reward_scaling, max_grad_norm=cfg.max_grad_norm,
            normalize_observations=True,
            network_factory=rpo.network_factory(rpo_config(cfg)),
            seed=seed, num_evals=cfg.num_epochs + 1, run_evals=False,
            log_training_metrics=True,
            training_metrics_steps=max(cfg.env_steps // 20, cfg.steps_per_training_step),
            progress_fn=progress)
    except Exception as err:  # report the trainer's failure as one line, e.g. on new jax
        first = (str(err).strip().splitlines() or [""])[0]
        raise ConfigError(f"stock brax ppo.train failed on jax {jax.__version__} "
                          f"({jax.default_backend()}): {type(err).__name__}: {first}") from err
    return make_policy, params, metrics, history


def train_seeds(benv: BraxBallBeam, cfg: BraxPPOConfig, log=print,
                concurrent: Optional[bool] = None):
    """Every seed of ``cfg`` through :func:`train_seed`: (make_policy, [params] and
    {seed: history} in seed order). ``concurrent`` (None: on an accelerator) runs the
    seeds' calls in one thread each. Why: every call traces and compiles its own programs
    on the host, then trains 4096 envs, which leave much of a GPU idle; side by side one
    seed's compile overlaps another's training and their kernels fill each other's gaps.
    Each seed's programs and inputs are those of a call on its own, so only the order in
    which the device runs them changes (on the CPU, bitwise the same results:
    tests/test_brax_env.py)."""
    if concurrent is None:
        concurrent = jax.default_backend() != "cpu"
    if concurrent and len(cfg.seeds) > 1:
        with ThreadPoolExecutor(len(cfg.seeds), thread_name_prefix="ppo-seed") as pool:
            out = list(pool.map(lambda seed: train_seed(benv, cfg, seed, log), cfg.seeds))
    else:
        out = [train_seed(benv, cfg, seed, log) for seed in cfg.seeds]
    return (out[0][0], [params for _, params, _, _ in out],
            {str(seed): o[3] for seed, o in zip(cfg.seeds, out)})


def policy_controller(benv: BraxBallBeam, make_policy) -> Controller:
    """The trained policy as a Controller (as rpo.make_policy_controller): params are ppo.train's
    (normalizer, policy, value); action = a_max * the deterministic (tanh of the mean) action."""
    obs_idx, a_max = benv.env.obs_idx, benv.env.cfg.task.a_max
    shown = jnp.ones(observation.SIZE, jnp.float32)  # what it trained on: every field

    def init(params, full_obs):
        return jnp.zeros((), jnp.float32)

    def act(params, cstate, full_obs):
        obs = {"state": observation.actor_input(full_obs, shown, obs_idx),
               "privileged_state": full_obs}
        action, _ = make_policy(params, deterministic=True)(obs, jax.random.PRNGKey(0))
        return a_max * action[0], cstate

    return Controller(name="brax_ppo", init=init, act=act)


def _export(path: Path, env_cfg: EnvConfig, cfg: BraxPPOConfig, stacked, prov: dict) -> str:
    """The trained seeds as a project policy file: ppo.train's networks are
    rpo.network_factory's of :func:`rpo_config`, which the sidecar holds, so
    (normalizer, policy, full mask) loads with policy.load_policy and re-evaluates with
    make eval. Returns its path."""
    normalizer, policy = stacked[0], stacked[1]
    mask = jnp.ones((cfg.num_seeds, observation.SIZE), jnp.float32)
    export_policy(path, env_cfg, rpo_config(cfg), (normalizer, policy, mask), cfg.seeds, prov)
    return to_dict(Path(path).resolve())


TRAINER = "brax ppo.train"  # the row's "trainer": its key's controller is "brax_ppo" (results.TRAINERS)


def row_key(v_max, obs: str = "full") -> results.RowKey:
    """The stock trainer's row ('Brax PPO (stock), v_max 0.5')."""
    return results.RowKey.of(results.TRAINERS[TRAINER], obs, v_max, "mlp", "stock")


def run(env_cfg: EnvConfig, cfg: BraxPPOConfig, eval_cfg: EvalConfig, out_dir: Path,
        budget: str, log=print, concurrent: Optional[bool] = None) -> dict:
    """Train every seed with stock ppo.train (:func:`train_seeds`; ``concurrent`` as there),
    evaluate them together on the fixed evaluation set, merge the row into
    ``out_dir/table1.json`` and write the training history beside it."""
    t_start = time.time()
    cfg.validate()
    eval_cfg.validate()
    check_failure_dominates(env_cfg.reward, cfg.discounting)
    benv = BraxBallBeam(env_cfg.validate())
    task = env_cfg.task
    log(f"stock brax ppo.train: {cfg.num_seeds} seed(s) x {cfg.env_steps:,} env steps, "
        f"{cfg.num_envs} envs, v_max {task.v_max}, on {results.device_name()} (jax {jax.__version__})")
    make_policy, trained, histories = train_seeds(benv, cfg, log, concurrent)
    train_wall = time.time() - t_start

    t_eval = time.time()
    stacked = jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *trained)
    per_ep, _ = evaluate(benv.env, policy_controller(benv, make_policy), stacked, eval_cfg,
                         batch_params=True)
    per_seed = [summarize({k: np.asarray(v)[i] for k, v in per_ep.items()})
                for i in range(cfg.num_seeds)]
    eval_wall = time.time() - t_eval

    key = row_key(task.v_max, task.obs)  # an RL row (its "controller") of another trainer
    row = results.make_row(key.label, "rl", key.obs, key.cap, cfg.seeds, per_seed,
                           actor=key.actor, tag=key.tag, trainer=TRAINER,
                           env_steps_per_seed=cfg.env_steps, budget=budget)
    prov = results.provenance({"env": env_cfg, "train": cfg, "eval": eval_cfg},
                              time.time() - t_start, seeds=cfg.seeds)
    prov.update({"train_wall_s": round(train_wall, 2), "eval_wall_s": round(eval_wall, 2)})
    out_dir = Path(out_dir)
    row["policy"] = _export(out_dir / "policies" / "table1_brax_ppo_full.msgpack", env_cfg, cfg,
                            stacked, prov)
    results.write_table(out_dir / "table1.json", "table1", [row], eval_cfg, task.p_g, prov)
    results.atomic_write_json(out_dir / "brax_ppo_history.json",
                              {"provenance": prov, "history": histories})
    log(results.format_table([row]))
    log(f"done: {prov['wall_s']:.0f} s (training {train_wall:.0f} s, evaluation "
        f"{eval_wall:.0f} s); row in {shown(out_dir / 'table1.json')}")
    return {"row": row, "history": histories, "provenance": prov}

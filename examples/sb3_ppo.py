"""Stable-Baselines3's PPO (PyTorch, CPU) on ``gymnasium.make_vec("BallBeam-v0", ...)``,
then the trained torch policy through OUR evaluation protocol: ``make gym-example``.

What it shows: a PyTorch library trains on the Gymnasium vector env as it would on any
other, and its policy is judged exactly as the paper's rows are (evaluate.py: 1000
episodes of 10 s from the fixed evaluation seed, SR / SE / CONT / CLIT / FR) through the
Controller interface.

Three parts:

1. :class:`SB3VecEnv`, a thin adapter from a Gymnasium ``VectorEnv`` (SAME_STEP autoreset)
   to SB3's own ``VecEnv``, which PPO takes (SB3 wraps single Gymnasium envs itself, not
   Gymnasium vector envs);
2. PPO with SB3's ``VecNormalize`` (running observation and reward normalisation: the
   observation's fields differ in scale by orders of magnitude, e' is millimetres);
3. :func:`jax_controller`: the trained actor copied into JAX (the torch MLP's weights, the
   same swish layers, the VecNormalize statistics), deterministic mean action
   a = a_max * clip(mean, -1, 1) as SB3's ``predict(deterministic=True)`` gives it, checked
   against torch on the evaluation's first observations before it is evaluated.

Writes experiments/results/gym_sb3_ppo.json (atomic, with provenance) and prints the
Table I-style line. Run from the repository root: ``make gym-example`` (installs the
``[torch]`` extra from requirements-torch.lock first); ``ARGS="--env-steps N"`` sets the budget.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import gymnasium
import jax
import jax.numpy as jnp
import numpy as np
import stable_baselines3
import torch
from gymnasium.vector import AutoresetMode
from stable_baselines3 import PPO
from stable_baselines3.common.callbacks import BaseCallback
from stable_baselines3.common.vec_env import VecEnv, VecMonitor, VecNormalize

import ballbeam_mjx
from ballbeam_mjx import gym_env, results
from ballbeam_mjx.config import ConfigError, EvalConfig, shown
from ballbeam_mjx.control.base import Controller
from ballbeam_mjx.env import BallBeamEnv
from ballbeam_mjx.evaluate import evaluate, initial_states, summarize
from ballbeam_mjx.observation import SIZE, actor_input

OUT = results.RESULTS_DIR / "gym_sb3_ppo.json"
ROW_NAME = "SB3 PPO (Gymnasium), v_max 0.5"


# ---- 1. the adapter --------------------------------------------------------------------------
class SB3VecEnv(VecEnv):
    """A Gymnasium ``VectorEnv`` in SAME_STEP autoreset mode as SB3's ``VecEnv``.

    SB3's contract: ``step_wait`` returns (obs, rewards, dones, infos: one dict per env);
    an env that finished returns its next episode's first observation, its last one in
    ``infos[i]["terminal_observation"]``, and ``"TimeLimit.truncated"`` when the episode was
    cut by time (PPO then bootstraps its value). That is Gymnasium's SAME_STEP mode with
    ``info["final_obs"]``; our episode metrics ride along in ``infos[i]["metrics"]``."""

    def __init__(self, venv: gymnasium.vector.VectorEnv):
        if venv.metadata.get("autoreset_mode") is not AutoresetMode.SAME_STEP:
            raise ConfigError("SB3VecEnv needs a vector env with autoreset_mode=SAME_STEP")
        self.venv = venv
        super().__init__(venv.num_envs, venv.single_observation_space, venv.single_action_space)

    def reset(self):
        seeds = None if self._seeds[0] is None else self._seeds
        obs, _ = self.venv.reset(seed=seeds)
        self._reset_seeds()
        return obs

    def step_async(self, actions) -> None:
        self._actions = np.asarray(actions, np.float32)

    def step_wait(self):
        obs, reward, terminated, truncated, info = self.venv.step(self._actions)
        dones = terminated | truncated
        infos = [{} for _ in range(self.num_envs)]
        for i in np.flatnonzero(dones):
            infos[i] = {"terminal_observation": info["final_obs"][i],
                        "TimeLimit.truncated": bool(truncated[i] and not terminated[i]),
                        "metrics": {k: float(v[i]) for k, v in info["final_info"]["metrics"].items()}}
        return obs, reward, dones, infos

    def close(self) -> None:
        self.venv.close()

    def get_attr(self, attr_name, indices=None):
        return [getattr(self.venv.unwrapped, attr_name) for _ in self._get_indices(indices)]

    def set_attr(self, attr_name, value, indices=None) -> None:
        setattr(self.venv.unwrapped, attr_name, value)

    def env_method(self, method_name, *args, indices=None, **kwargs):
        raise NotImplementedError("the episodes are one jitted batch: no per-env methods")

    def env_is_wrapped(self, wrapper_class, indices=None):
        return [False for _ in self._get_indices(indices)]


# ---- 2. training -----------------------------------------------------------------------------
# SB3's PPO with RPO's CPU preset where the two have the same knob (experiments/presets.py:
# 256 envs x 32 steps a rollout, 4 minibatches, 16 epochs, 64 x 64 swish MLPs, learning
# rate 3e-4 decaying linearly to 3e-5 over the budget, gamma 0.99, GAE 0.95, clip 0.2) and
# an initial std of 0.3 on the [-1, 1] action (RPO's init_noise_std; SB3's 1.0 swings the
# beam off at once). SB3's defaults otherwise (a Gaussian clipped to the action space, not
# RPO's tanh-normal). Tried first at a constant 3e-4 (1M env steps): the rollouts' SR rose
# to about 60% by 430k env steps and fell to about 0% by 800k (docs/gymnasium.md).
PPO_KWARGS = {"batch_size": 2048, "n_epochs": 16, "gamma": 0.99, "gae_lambda": 0.95,
              "clip_range": 0.2, "ent_coef": 0.0}
LEARNING_RATE = (3e-4, 3e-5)  # start, end
HIDDEN, LOG_STD_INIT = (64, 64), float(np.log(0.3))


def learning_rate(progress_remaining: float) -> float:
    """SB3's schedule form (1 at the start, 0 at the end): LEARNING_RATE's linear decay."""
    start, end = LEARNING_RATE
    return end + (start - end) * progress_remaining


def ppo(venv: VecNormalize, seed: int, n_steps: int) -> PPO:
    """SB3's PPO on the normalised vector env (PPO_KWARGS)."""
    return PPO("MlpPolicy", venv, n_steps=n_steps, seed=seed, device="cpu", verbose=0,
               learning_rate=learning_rate,
               policy_kwargs={"net_arch": {"pi": list(HIDDEN), "vf": list(HIDDEN)},
                              "activation_fn": torch.nn.SiLU, "log_std_init": LOG_STD_INIT},
               **PPO_KWARGS)


def train(num_envs: int, env_steps: int, seed: int, n_steps: int, log=print):
    """(PPO model, VecNormalize, wall s, env steps run, episode metrics of the last episodes)."""
    venv = gymnasium.make_vec(ballbeam_mjx.GYM_ENV_ID, num_envs=num_envs,
                              vectorization_mode="vector_entry_point",
                              autoreset_mode=AutoresetMode.SAME_STEP)
    sb3 = VecNormalize(VecMonitor(SB3VecEnv(venv)), norm_obs=True, norm_reward=True,
                       clip_obs=10.0, gamma=0.99)
    model = ppo(sb3, seed, n_steps)
    t0 = time.time()
    model.learn(total_timesteps=env_steps, callback=_Progress(log, env_steps))
    return model, sb3, time.time() - t0, int(model.num_timesteps)


class _Progress(BaseCallback):
    """A line per rollout: env steps, steps/s, mean return and SR of the episodes ended."""

    def __init__(self, log, total: int):
        super().__init__()
        self.log, self.total, self.t0, self.ended = log, total, time.time(), []

    def _on_step(self) -> bool:
        self.ended += [i["metrics"] for i in self.locals["infos"] if "metrics" in i]
        return True

    def _on_rollout_end(self) -> None:
        n = self.model.num_timesteps
        rets = [e["r"] for e in self.model.ep_info_buffer]
        sr = 100.0 * np.mean([m["SR"] for m in self.ended]) if self.ended else float("nan")
        self.log(f"  {n:>9,} / {self.total:,} env steps, {n / (time.time() - self.t0):,.0f}/s: "
                 f"return {np.mean(rets) if rets else float('nan'):.1f}, episode SR {sr:.1f}% "
                 f"({len(self.ended)} ended)")
        self.ended = []


# ---- 3. the torch policy as our Controller -----------------------------------------------------
def actor_params(model: PPO, norm: VecNormalize) -> dict:
    """The deterministic actor as numpy arrays: the VecNormalize statistics, the MLP's
    layers (weights as [in, out]) and the action head."""
    pi = model.policy
    linears = [m for m in pi.mlp_extractor.policy_net if isinstance(m, torch.nn.Linear)]
    t = lambda x: x.detach().cpu().numpy().astype(np.float32)
    return {"mean": norm.obs_rms.mean.astype(np.float32),
            "std": np.sqrt(norm.obs_rms.var + norm.epsilon).astype(np.float32),
            "clip": np.float32(norm.clip_obs),
            "layers": [(t(l.weight).T, t(l.bias)) for l in linears],
            "head": (t(pi.action_net.weight).T, t(pi.action_net.bias))}


def actor_mean(params, obs):
    """The torch actor's Gaussian mean in JAX: normalise, swish (SiLU) layers, linear head."""
    x = jnp.clip((obs - params["mean"]) / params["std"], -params["clip"], params["clip"])
    for w, b in params["layers"]:
        x = jax.nn.silu(x @ w + b)
    w, b = params["head"]
    return (x @ w + b)[..., 0]


def jax_controller(env: BallBeamEnv) -> Controller:
    """The actor as a Controller on the full observation: the task's fields (the layout
    the env trained on), a = a_max * clip(mean, -1, 1); no memory."""
    mask = jnp.ones(SIZE, jnp.float32)  # every field readable; the layout selects
    a_max = env.cfg.task.a_max

    def act(params, cstate, full_obs):
        obs = actor_input(jnp.asarray(full_obs, jnp.float32), mask, env.obs_idx)
        return a_max * jnp.clip(actor_mean(params, obs), -1.0, 1.0), cstate

    return Controller(name="sb3_ppo", init=lambda params, full_obs: (), act=act)


def check_copy(model: PPO, norm: VecNormalize, params, env: BallBeamEnv, episodes: int = 256) -> float:
    """The largest |JAX - torch| deterministic action over the evaluation set's first
    observations (a wrong copy fails here, before any number is reported)."""
    obs = np.asarray(initial_states(env, EvalConfig().seed, episodes).obs)
    torch_a, _ = model.predict(norm.normalize_obs(obs), deterministic=True)
    jax_a = np.clip(np.asarray(actor_mean(params, jnp.asarray(obs))), -1.0, 1.0)
    return float(np.max(np.abs(jax_a - torch_a[:, 0])))


# ---- the job ---------------------------------------------------------------------------------
def parse(argv) -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--env-steps", type=int, default=1_048_576, help="PPO's budget (env steps)")
    p.add_argument("--num-envs", type=int, default=256, help="episodes of the vector env")
    p.add_argument("--n-steps", type=int, default=32, help="PPO's rollout per env")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=OUT)
    args = p.parse_args(argv)
    if min(args.env_steps, args.num_envs, args.n_steps) < 1 or args.seed < 0:
        p.error("--env-steps, --num-envs and --n-steps must be >= 1, --seed >= 0")
    return args


def command_line(argv) -> str:
    """The command as given: make's (BALLBEAM_COMMAND), else this script's own line."""
    args = sys.argv[1:] if argv is None else list(argv)
    return os.environ.get("BALLBEAM_COMMAND") or " ".join(["python examples/sb3_ppo.py", *args])


def main(argv=None) -> int:
    args = parse(argv)
    torch.set_num_threads(1)  # JAX's step has the cores; SB3's small MLPs need no more
    t_start = time.time()
    print(f"SB3 PPO on {args.num_envs} BallBeam-v0 episodes, {args.env_steps:,} env steps (CPU)")
    model, norm, train_s, steps = train(args.num_envs, args.env_steps, args.seed, args.n_steps)
    env = gym_env.core(gym_env.settings()).env  # the env it trained on (v_max 0.5, full obs)
    params = jax.tree_util.tree_map(jnp.asarray, actor_params(model, norm))
    gap = check_copy(model, norm, params, env)
    if gap > 1e-4:
        raise SystemExit(f"error: the JAX copy of the policy differs from torch by {gap:.2e}")
    print(f"trained in {train_s:.0f} s; JAX copy matches torch to {gap:.1e}; evaluating "
          f"(1000 episodes x 10 s)")
    eval_cfg = EvalConfig()
    metrics, _ = evaluate(env, jax_controller(env), params, eval_cfg)
    metrics = jax.tree_util.tree_map(np.asarray, metrics)
    row = results.make_row(ROW_NAME, "sb3_ppo", "full", env.cfg.task.v_max, [args.seed],
                           [summarize(metrics)], episodes=[metrics], env_steps=steps,
                           train_wall_s=round(train_s, 1), num_envs=args.num_envs)
    print(results.format_table([row]))
    config = {"env": env.cfg, "eval": eval_cfg, "args": {k: str(v) for k, v in vars(args).items()},
              "ppo": dict(PPO_KWARGS, n_steps=args.n_steps, learning_rate=list(LEARNING_RATE), net_arch=list(HIDDEN), activation="silu",
                          log_std_init=LOG_STD_INIT, vec_normalize=True),
              "versions": {"torch": torch.__version__, "stable_baselines3": stable_baselines3.__version__,
                           "gymnasium": gymnasium.__version__}}
    doc = {"rows": [row], "jax_torch_action_gap": gap,
           "provenance": results.provenance(config, time.time() - t_start, seeds=[args.seed],
                                            command=command_line(argv))}
    results.atomic_write_json(args.out, doc)
    print(f"wrote {shown(args.out)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

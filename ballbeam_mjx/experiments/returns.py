"""``make noise-returns``: why a policy on PID's inputs learned to drop the ball under noise.

The noise-trained RL actor on PID's inputs ended early in every episode (Table V, FR 100%
in every seed and condition, noise x0 included). The candidate: the early-termination
exploit. With negative step rewards, a policy that cannot steer pays for every step it
keeps the ball, and the failure penalty k5 ends that bill; if the discounted costs to
come exceed k5, dropping the ball is the better return. This job measures it: the mean
discounted training return (gamma of the training config) of 5 s training episodes
under sensor noise, for the committed noise-trained policy on PID's inputs and for a
controller on the same information that keeps the ball (the filtered PID at the same
cap), under the reward without the step-cost cap and with it (RewardConfig.cost_cap).
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from .. import results
from ..config import EnvConfig, EvalConfig, RewardConfig, shown
from ..design.sensor_noise import FILTERED_CONTROLLER, FILTERED_GAINS_PATH, load_filtered_gains
from ..env import BallBeamEnv, reward_sum, reward_terms
from ..evaluate import Disturbance, evaluate
from ..policy import load_policy

RETURNS_SEED = 97531  # training-like initial states, never the evaluation set
NOISES = (0.0, 1.0)  # x sensing.NOISE_STD


def discounted_returns(env: BallBeamEnv, traces: dict, rw: RewardConfig, gamma: float) -> np.ndarray:
    """Per episode (the traces' last axis is time, t_0..t_T), the discounted return of the
    reward ``rw`` (with its cost cap, or without it: cost_cap = inf): each step's terms from
    the trace, the failure penalty at the step the episode ends early, nothing after it."""
    task, L = env.cfg.task, env.cfg.physics.beam_length
    e, theta = jnp.asarray(traces["e"])[..., 1:], jnp.asarray(traces["theta"])[..., 1:]
    p_b = e + task.p_g
    ended = (jnp.abs(theta) > task.theta_max) | (p_b < 0.0) | (p_b > L)
    first = jnp.cumsum(ended, axis=-1) == 1  # the terminal step (frozen after it)
    before = jnp.cumsum(ended, axis=-1) == 0
    r = reward_sum(rw, reward_terms(rw, e, jnp.asarray(traces["v_b"])[..., 1:],
                                    jnp.asarray(traces["v_rz"])[..., 1:],
                                    jnp.asarray(traces["a"])[..., 1:], first & ended,
                                    jnp.float32(task.e_goal)))
    disc = gamma ** jnp.arange(e.shape[-1], dtype=jnp.float32)
    return np.asarray(jnp.sum(jnp.where(before | first, r, 0.0) * disc, axis=-1))


def run(env_cfg: EnvConfig, policy_path: Path, filtered_gains_path: Path, out: Path,
        episodes: int = 200, log=print) -> dict:
    """Both controllers' mean discounted returns and FR per noise level, without and with
    the cost cap, into ``out`` (JSON with provenance)."""
    t0 = time.time()
    env, rl_ctrl, rl_params, seeds, meta = load_policy(policy_path)
    gamma, cap = meta["train"]["discounting"], meta["env"]["task"]["v_max"]
    fpid = load_filtered_gains(filtered_gains_path)[cap]
    ev = EvalConfig(episodes=episodes, duration_s=env.cfg.task.episode_s, seed=RETURNS_SEED)
    uncapped = dataclasses.replace(env_cfg.reward, cost_cap=float("inf"))
    rows = []
    for noise in NOISES:
        dist = Disturbance.make(noise_scale=noise)
        for label, ctrl, params, batch in (
                (f"RL (pid obs, noise-trained), {len(seeds)} seeds", rl_ctrl, rl_params, True),
                ("PID filtered", FILTERED_CONTROLLER(env.cfg.task.dt), fpid, False)):
            per_ep, tr = evaluate(env, ctrl, params, ev, keep_traces=True, batch_params=batch,
                                  v_max=cap, disturbance=dist)
            tr = jax.tree_util.tree_map(np.asarray, tr)
            row = {"controller": label, "noise": noise, "v_max": cap,
                   "FR": float(100 * np.mean(per_ep["FR"])),
                   "return_without_cap": float(np.mean(discounted_returns(env, tr, uncapped, gamma))),
                   "return_with_cap": float(np.mean(discounted_returns(env, tr, env_cfg.reward, gamma)))}
            rows.append(row)
            log(f"  noise x{noise:g}, {label:<36} FR {row['FR']:5.1f}%  return without the cap "
                f"{row['return_without_cap']:8.2f}, with it {row['return_with_cap']:8.2f}")
    prov = results.provenance({"env": env_cfg, "eval": ev, "gamma": gamma, "noises": NOISES,
                               "policy": shown(policy_path), "filtered_gains": shown(filtered_gains_path)},
                              time.time() - t0, seeds=seeds)
    doc = {"rows": rows, "failure_penalty": env_cfg.reward.k5, "cost_cap": env_cfg.reward.cost_cap,
           "provenance": prov}
    results.atomic_write_json(out, doc)
    log(f"wrote {shown(out)}")
    return doc


def add_parser(sub, common) -> None:
    p = sub.add_parser("noise-returns", help="the discounted training returns of the noise-trained "
                                             "RL on PID's inputs and of the filtered PID, with "
                                             "and without the step-cost cap -> noise_returns.json")
    common(p)
    p.add_argument("--policy", default=str(results.POLICY_DIR / "table5_mlp_pid_vmax0.5.msgpack"),
                   help="the policy (default: Table V's noise-trained RL on PID's inputs)")
    p.add_argument("--out", default=str(results.RESULTS_DIR / "noise_returns.json"))
    p.set_defaults(func=lambda args, s: run(s.env, Path(args.policy), FILTERED_GAINS_PATH,
                                            Path(args.out), args.episodes or 200))

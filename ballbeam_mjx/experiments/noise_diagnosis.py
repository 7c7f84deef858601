"""``make noise-diagnosis``: why Table V's baselines on PID's information failed.

1. The noise-trained RL actor on PID's inputs, trained on the unfiltered differences,
   ended early in every episode (FR 100% in every seed and condition, noise x0 included);
   through the filter it keeps the ball but rarely settles. For a policy that drops the
   ball the first candidate is the early-termination exploit. With negative step rewards a
   policy that cannot steer pays for every step it keeps the ball, and the failure penalty
   k5 ends that bill; if the discounted costs to come exceed k5, dropping the ball is the
   better return.
   :func:`returns` measures it: the mean discounted training return (the training's
   gamma) of 5 s training episodes under sensor noise, for that policy and for a
   controller on the same information that keeps the ball (the filtered PID at the same
   cap), without the step-cost cap and with it (RewardConfig.cost_cap).
2. The filtered PID reached SR 38% at noise x0 where the plain PID reaches 100%.
   :func:`filter_lag` takes it apart at the tightest cap: the plain and the filtered
   design's gains, each with and without the filter, at noise x0 and x1.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from .. import results
from ..cap import VelocityCap
from ..config import EnvConfig, EvalConfig, RewardConfig, shown
from ..constants import PID_CAPS
from ..control import pid
from ..design import envs, pid_search
from ..design.sensor_noise import FILTERED_CONTROLLER, FILTERED_GAINS_PATH, load_filtered_gains
from ..env import BallBeamEnv, reward_sum, reward_terms
from ..evaluate import Disturbance, evaluate, summarize
from ..policy import load_policy

RETURNS_SEED = 97531  # the diagnosis's initial states: not the evaluation set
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


def returns(env_cfg: EnvConfig, policy_path: Path, fpid_gains: dict, episodes: int, log) -> list[dict]:
    """Both controllers' mean discounted returns and FR per noise level, without and with
    the cost cap (the policy's own env, cap and gamma)."""
    env, rl_ctrl, rl_params, seeds, meta = load_policy(policy_path)
    gamma, cap = meta["train"]["discounting"], meta["env"]["task"]["v_max"]
    fpid = fpid_gains[cap]
    ev = EvalConfig(episodes=episodes, duration_s=env.cfg.task.episode_s, seed=RETURNS_SEED)
    uncapped = dataclasses.replace(env_cfg.reward, cost_cap=float("inf"))
    rows = []
    for noise in NOISES:
        dist = Disturbance.make(noise_scale=noise)
        for label, ctrl, params, batch in (
                (f"RL (pid obs, noise-trained), {len(seeds)} seeds", rl_ctrl, rl_params, True),
                ("PID filtered", FILTERED_CONTROLLER(env.cfg.task.dt), fpid, False)):
            per_ep, tr = evaluate(env, ctrl, params, ev, keep_traces=True, batch_params=batch,
                                  v_max=VelocityCap.parse(cap).limit, disturbance=dist)
            tr = jax.tree_util.tree_map(np.asarray, tr)
            row = {"controller": label, "noise": noise, "v_max": cap,
                   "FR": float(100 * np.mean(per_ep["FR"])),
                   "return_without_cap": float(np.mean(discounted_returns(env, tr, uncapped, gamma))),
                   "return_with_cap": float(np.mean(discounted_returns(env, tr, env_cfg.reward, gamma)))}
            rows.append(row)
            log(f"  noise x{noise:g}, {label:<36} FR {row['FR']:5.1f}%  return without the cap "
                f"{row['return_without_cap']:8.2f}, with it {row['return_with_cap']:8.2f}")
    return rows


def filter_lag(env_cfg: EnvConfig, pid_gains: dict, fpid_gains: dict, episodes: int, log,
               cap: float = PID_CAPS[0]) -> list[dict]:
    """The plain PID's gains and the filtered design's, each with no filter (Tf = Te = 0)
    and with the design's filter, at noise x0 and x1: what the filter costs where there is
    no noise, and what leaving it out costs where there is."""
    env = envs.pid_env(env_cfg)
    ctrl, f = FILTERED_CONTROLLER(env.cfg.task.dt), fpid_gains[cap]
    ev = EvalConfig(episodes=episodes, seed=RETURNS_SEED)
    rows = []
    for gains_of, g in (("searched PID", pid_gains[cap]), ("filtered design", f)):
        for filtered in (False, True):
            p = pid.FilteredPIDGains.make(g.kp, g.ti, g.td, f.tf if filtered else 0.0,
                                          f.te if filtered else 0.0)
            for noise in NOISES:
                m = summarize(evaluate(env, ctrl, p, ev, v_max=cap,
                                       disturbance=Disturbance.make(noise_scale=noise))[0])
                rows.append({"gains": gains_of, "filter": filtered, "tf": float(p.tf),
                             "te": float(p.te), "noise": noise, "v_max": cap,
                             **{k: m[k] for k in ("SR", "FR", "CONT_s")}})
                log(f"  {gains_of:<16} {'with' if filtered else 'without'} the filter, noise "
                    f"x{noise:g}: SR {m['SR']:5.1f}%, FR {m['FR']:5.1f}%, CONT {m['CONT_s']:.2f} s")
    return rows


def run(env_cfg: EnvConfig, policy_path: Path, filtered_gains_path: Path, out: Path,
        episodes: int = 200, log=print) -> dict:
    """Both diagnoses into ``out`` (JSON with provenance)."""
    t0 = time.time()
    fpid = load_filtered_gains(filtered_gains_path)
    log("returns under noise, without and with the step-cost cap")
    ret = returns(env_cfg, policy_path, fpid, episodes, log)
    log("the filtered PID's filter, with and without noise")
    lag = filter_lag(env_cfg, pid_search.load_gains(), fpid, episodes, log)
    prov = results.provenance({"env": env_cfg, "episodes": episodes, "seed": RETURNS_SEED,
                               "noises": NOISES, "policy": shown(policy_path),
                               "filtered_gains": shown(filtered_gains_path)},
                              time.time() - t0, seeds=[RETURNS_SEED])
    doc = {"returns": ret, "filter_lag": lag, "failure_penalty": env_cfg.reward.k5,
           "cost_cap": env_cfg.reward.cost_cap, "provenance": prov}
    results.atomic_write_json(out, doc)
    log(f"wrote {shown(out)}")
    return doc


def add_parser(sub, common) -> None:
    p = sub.add_parser("noise-diagnosis", help="why Table V's baselines on PID's information "
                                               "failed: returns with and without the step-cost "
                                               "cap, the filter's lag -> noise_diagnosis.json")
    common(p)
    p.add_argument("--policy", default=str(results.POLICY_DIR / "table5_mlp_pid_vmax0.5.msgpack"),
                   help="the policy (default: Table V's noise-trained RL on PID's inputs)")
    p.add_argument("--out", default=str(results.RESULTS_DIR / "noise_diagnosis.json"))
    p.set_defaults(func=lambda args, s: run(s.env, Path(args.policy), FILTERED_GAINS_PATH,
                                            Path(args.out), args.episodes or 200))

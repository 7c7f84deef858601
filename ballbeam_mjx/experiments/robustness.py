"""``make robustness``: full-observation RL, the best PID and LQR under perturbations.

Every condition is data, so each controller runs ALL conditions in one compiled program:
a goal p_g is part of the initial state, a goal switch, a ball impulse, observation noise
and latency are an evaluate.Disturbance, and the plant changes (ball/beam mass, rope
length) are the few MJX model fields they touch, stacked over conditions and swapped into
the model inside the program. The controllers keep their nominal gains and parameters; the
low-level SE(3) controller is the same (its integrator absorbs load changes). Initial
states: the evaluation protocol's (fixed seed, ball uniform on [0.05, 0.95] m, at rest).
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Optional

import jax
import jax.numpy as jnp
import numpy as np

from .. import randomize, registry, results, sensing
from ..cap import VelocityCap
from ..config import ConfigError, EnvConfig, EvalConfig
from ..env import BallBeamEnv
from ..design.controllers import load, suite
from ..design.envs import full_env
from ..evaluate import EPISODES, Disturbance, along, initial_states, program, summarize
from . import plots


@dataclasses.dataclass(frozen=True)
class Condition:
    name: str
    physics: tuple = ()  # (field, scale) pairs on PhysicsConfig
    p_g: Optional[float] = None  # goal (None: the task's)
    disturbance: tuple = ()  # Disturbance.make keyword pairs; steps at 60 Hz


HALF = 300  # 5 s into a 10 s episode
CONDITIONS = (
    Condition("nominal"),
    *(Condition(f"goal {g:g}", p_g=g) for g in (0.2, 0.35, 0.65, 0.8)),
    Condition("goal switch 0.5->0.3 at 5 s", disturbance=(("switch_step", HALF), ("switch_to", 0.3))),
    Condition("ball impulse 0.2 m/s at 5 s", disturbance=(("impulse_step", HALF), ("impulse_dv", 0.2))),
    Condition("ball mass -30%", physics=(("ball_mass", 0.7),)),
    Condition("ball mass +30%", physics=(("ball_mass", 1.3),)),
    Condition("beam mass -30%", physics=(("beam_mass", 0.7),)),
    Condition("beam mass +30%", physics=(("beam_mass", 1.3),)),
    Condition("rope -20%", physics=(("rope_length", 0.8),)),
    Condition("rope +20%", physics=(("rope_length", 1.2),)),
    # Noise std x sensing.NOISE_STD (1 mm on e, 0.01 m/s on v_b, 5 mrad on theta, 0.05 rad/s on
    # omega); e' and e'' come from the noisy e, so x1 is hard on every differencing law.
    Condition("obs noise x0.1", disturbance=(("noise_scale", 0.1),)),
    Condition("obs noise x1", disturbance=(("noise_scale", 1.0),)),
    Condition("latency 1 step", disturbance=(("delay", 1),)),
)
# The MJX model fields the physics conditions change: randomize.MODEL_FIELDS (tests hold
# that nothing else moves).
MODEL_FIELDS = randomize.MODEL_FIELDS


def _env(env_cfg: EnvConfig, cond: Condition) -> BallBeamEnv:
    ph = env_cfg.physics
    ph = dataclasses.replace(ph, **{f: getattr(ph, f) * s for f, s in cond.physics})
    return full_env(dataclasses.replace(env_cfg, physics=ph))


def stack_conditions(env_cfg: EnvConfig, conds, eval_cfg: EvalConfig):
    """(template env, model fields [C, ...], initial states [C, E], disturbances [C],
    noise keys [C, E]) for the conditions."""
    base = _env(env_cfg, Condition("nominal"))
    fields, states, dists = [], [], []
    for c in conds:
        env = _env(env_cfg, c)
        p_g = env.cfg.task.p_g if c.p_g is None else c.p_g
        if not 0.0 < p_g < env.cfg.physics.beam_length:
            raise ConfigError(f"robustness condition {c.name!r}: goal {p_g} is off the beam")
        states.append(initial_states(env, eval_cfg.seed, eval_cfg.episodes, p_g))
        fields.append({f: getattr(env.model, f) for f in MODEL_FIELDS})
        dists.append(Disturbance.make(**dict(c.disturbance)))
    stack = lambda xs: jax.tree_util.tree_map(lambda *a: jnp.stack(a), *xs)
    noise_keys = sensing.noise_keys(eval_cfg.seed, eval_cfg.episodes)
    noise_keys = jnp.broadcast_to(noise_keys, (len(conds),) + noise_keys.shape)
    return base, stack(fields), stack(states), stack(dists), noise_keys


def evaluate_suite(env_cfg: EnvConfig, controller, params, v_max, eval_cfg: EvalConfig,
                   conds=CONDITIONS, batch_params: bool = False) -> dict:
    """Per-episode metrics [params?, conditions, episodes] of one controller, one program
    (evaluate.program): per condition its model fields, initial states, disturbance and
    noise keys."""
    env, fields, states, dists, keys = stack_conditions(env_cfg, conds, eval_cfg)
    axes = (EPISODES, along("state", "disturbance", "key", "model"))
    axes += (along("params"),) if batch_params else ()
    v_max = jnp.float32(VelocityCap.parse(v_max).limit)
    out = program(env, controller, eval_cfg, axes)(params, v_max, states, dists, keys, fields)[0]
    return jax.tree_util.tree_map(np.asarray, out)


def run(env_cfg: EnvConfig, eval_cfg: EvalConfig, table_path: Path, fig_path: Optional[Path],
        policy_path: Path, pid_gains_path: Path, lqr_gains_path: Path, conds=CONDITIONS,
        log=print) -> dict:
    t0 = time.time()
    rows, sr = [], []
    files = {"pid": pid_gains_path, "lqr": lqr_gains_path}
    members = suite(env_cfg, load(registry.ROBUSTNESS, policy_path, files))
    for key, ctrl, params, cap, seeds in members:
        t1 = time.time()
        per_ep = evaluate_suite(env_cfg, ctrl, params, cap, eval_cfg, conds,
                                batch_params=seeds is not None)
        if seeds is None:
            per_ep = {k: v[None] for k, v in per_ep.items()}
        log(f"  {key.label}: {len(conds)} conditions x {eval_cfg.episodes} episodes"
            f" x {per_ep['SR'].shape[0]} run(s) in {time.time() - t1:.1f} s")
        sr.append([])
        for j, c in enumerate(conds):
            episodes = [{k: v[s, j] for k, v in per_ep.items()} for s in range(per_ep["SR"].shape[0])]
            per_seed = [summarize(ep) for ep in episodes]
            # episodes: every row carries its interval over the episodes (a one-run row's ci95)
            row = results.key_row(key, seeds or [0], per_seed, condition=c.name, episodes=episodes)
            rows.append(row)
            sr[-1].append(row["SR"]["mean"])
    prov = results.provenance({"env": env_cfg, "eval": eval_cfg,
                               "conditions": [dataclasses.asdict(c) for c in conds],
                               "policy": str(policy_path), "pid_gains": str(pid_gains_path),
                               "lqr_gains": str(lqr_gains_path)}, time.time() - t0)
    doc = results.write_table(table_path, "table4", rows, eval_cfg, env_cfg.task.p_g, prov,
                              replace_all=True)
    labels = list(dict.fromkeys(r["controller_label"] for r in rows))
    if fig_path is not None:
        plots.heatmap(labels, [c.name for c in conds], sr, fig_path,
                      f"Robustness: SR (%) on {eval_cfg.episodes} episodes x {eval_cfg.duration_s:g} s")
    log(results.format_grid(labels, [c.name for c in conds], sr))
    return doc

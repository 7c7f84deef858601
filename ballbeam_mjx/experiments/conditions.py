"""Conditions of a controller x condition table (Table IV's robustness suite, Table V's
sensor noise): one condition type, one evaluator and one rows function both tables use.

A condition is data, so a controller (or Table V's bank of controllers) runs ALL
conditions in one compiled program: a goal p_g is part of the initial state, a goal
switch, a ball impulse, sensor noise and latency are an evaluate.Disturbance, and the
plant changes (ball/beam mass, rope length) are the few MJX model fields they touch
(randomize.MODEL_FIELDS), stacked over conditions and swapped into the model inside the
program. Where no condition moves the plant or the goal, every condition shares one set
of initial states and the nominal model (Table V). Initial states: the evaluation
protocol's (fixed seed, ball uniform on [0.05, 0.95] m, at rest); noise draws: the same
for every controller and condition (sensing.noise_keys).
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from .. import randomize, results, sensing
from ..cap import limits
from ..config import ConfigError, EnvConfig, EvalConfig
from ..control.base import Controller
from ..design.envs import full_env
from ..env import BallBeamEnv
from ..evaluate import EPISODES, RUNS, Disturbance, along, initial_states, program, summarize

# The MJX model fields the physics conditions change (tests hold that nothing else moves).
MODEL_FIELDS = randomize.MODEL_FIELDS


@dataclasses.dataclass(frozen=True)
class Condition:
    name: str
    physics: tuple = ()  # (field, scale) pairs on PhysicsConfig
    p_g: Optional[float] = None  # goal (None: the task's)
    disturbance: tuple = ()  # Disturbance.make keyword pairs; steps at 60 Hz

    @property
    def noise(self) -> float:
        """Its sensor noise, x sensing.NOISE_STD (0: exact sensors)."""
        return float(dict(self.disturbance).get("noise_scale", 0.0))

    @property
    def delay(self) -> int:
        """Its steps of observation latency."""
        return int(dict(self.disturbance).get("delay", 0))


def sensors(name: str, noise: float, delay: int = 0) -> Condition:
    """The sensors at ``noise`` x sensing.NOISE_STD with ``delay`` steps of latency: Table
    IV's "obs noise x1" and Table V's "noise x1" are this one disturbance."""
    return Condition(name, disturbance=(("noise_scale", noise), ("delay", delay)))


def condition_env(env_cfg: EnvConfig, cond: Condition) -> BallBeamEnv:
    """The full-observation env of a condition's plant (every controller selects from it)."""
    ph = env_cfg.physics
    ph = dataclasses.replace(ph, **{f: getattr(ph, f) * s for f, s in cond.physics})
    return full_env(dataclasses.replace(env_cfg, physics=ph))


def _moves_plant(conds: Sequence[Condition]) -> bool:
    return any(c.physics or c.p_g is not None for c in conds)


def stack_conditions(env_cfg: EnvConfig, conds: Sequence[Condition], eval_cfg: EvalConfig):
    """(template env, model fields [C, ...], initial states [C, E], disturbances [C],
    noise keys [C, E]) for the conditions."""
    base = condition_env(env_cfg, Condition("nominal"))
    fields, states, dists = [], [], []
    for c in conds:
        env = condition_env(env_cfg, c)
        p_g = env.cfg.task.p_g if c.p_g is None else c.p_g
        if not 0.0 < p_g < env.cfg.physics.beam_length:
            raise ConfigError(f"condition {c.name!r}: goal {p_g} is off the beam")
        states.append(initial_states(env, eval_cfg.seed, eval_cfg.episodes, p_g))
        fields.append({f: getattr(env.model, f) for f in MODEL_FIELDS})
        dists.append(Disturbance.make(**dict(c.disturbance)))
    stack = lambda xs: jax.tree_util.tree_map(lambda *a: jnp.stack(a), *xs)
    noise_keys = sensing.noise_keys(eval_cfg.seed, eval_cfg.episodes)
    noise_keys = jnp.broadcast_to(noise_keys, (len(conds),) + noise_keys.shape)
    return base, stack(fields), stack(states), stack(dists), noise_keys


def _shared_inputs(env_cfg: EnvConfig, conds: Sequence[Condition], eval_cfg: EvalConfig):
    """As :func:`stack_conditions` where no condition moves the plant or the goal: one set
    of initial states and noise keys, the nominal model, disturbances [C]."""
    env = condition_env(env_cfg, Condition("nominal"))
    dists = jax.tree_util.tree_map(lambda *x: jnp.stack(x), *[
        Disturbance.make(**dict(c.disturbance)) for c in conds])
    return (env, None, initial_states(env, eval_cfg.seed, eval_cfg.episodes), dists,
            sensing.noise_keys(eval_cfg.seed, eval_cfg.episodes))


def evaluate_conditions(env_cfg: EnvConfig, controller: Controller, params, caps,
                        eval_cfg: EvalConfig, conds: Sequence[Condition],
                        runs: bool = False) -> dict:
    """Per-episode metrics [runs?, conditions, episodes] of one controller, one compiled
    program (evaluate.program). ``runs``: params and ``caps`` have a leading axis of runs
    (RL seeds, Table V's bank members); else ``caps`` is the one cap."""
    if _moves_plant(conds):
        env, fields, states, dists, keys = stack_conditions(env_cfg, conds, eval_cfg)
        axes = (EPISODES, along("state", "disturbance", "key", "model"))
    else:
        env, fields, states, dists, keys = _shared_inputs(env_cfg, conds, eval_cfg)
        axes = (EPISODES, along("disturbance"))
    v_max = jnp.asarray(limits(caps)) if runs else jnp.float32(limits([caps])[0])
    out = program(env, controller, eval_cfg, axes + ((RUNS,) if runs else ()))(
        params, v_max, states, dists, keys, fields)[0]
    return jax.tree_util.tree_map(np.asarray, out)


@dataclasses.dataclass(frozen=True)
class Run:
    key: results.RowKey  # the row it is one run of (its label: the name before " | condition")
    params: Any = None
    seed: int = 0
    extra: tuple = ()  # (key, value) pairs for the row
    kind: str = ""  # Table V: its bank member (registry name, "rl" or "rl_noise")

    @property
    def v_max(self) -> Optional[float]:
        return self.key.cap


def grid_rows(runs: Sequence[Run], per_ep: dict, conds: Sequence[Condition],
              fields: Callable[[Condition], dict] = lambda c: {}) -> list[dict]:
    """One row per row key and condition from per-episode metrics [runs, conditions,
    episodes]; the runs (RL seeds) of a key make one row, ``fields(condition)`` added."""
    rows = []
    for key in dict.fromkeys(r.key for r in runs):
        idx = [i for i, r in enumerate(runs) if r.key == key]
        for j, c in enumerate(conds):
            episodes = [{k: v[i, j] for k, v in per_ep.items()} for i in idx]
            # episodes: every row carries its interval over the episodes (a one-run row's ci95)
            rows.append(results.key_row(
                key, [runs[i].seed for i in idx], [summarize(ep) for ep in episodes],
                condition=c.name, episodes=episodes, **fields(c), **dict(runs[idx[0]].extra)))
    return rows


def sr_grid(rows: Sequence[dict]) -> tuple[list[str], list[list[float]]]:
    """(controller labels, SR [controller][condition]) of a grid's rows, as the figures
    and the log show them."""
    labels = list(dict.fromkeys(r["controller_label"] for r in rows))
    return labels, [[r["SR"]["mean"] for r in rows if r["controller_label"] == l] for l in labels]

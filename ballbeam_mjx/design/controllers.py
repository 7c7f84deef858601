"""The committed controllers, loaded in one place for the tables the registry
(ballbeam_mjx/registry.py) names: the RL policy file (every seed) and each registered
controller's committed parameters per cap (experiments/configs/). The robustness suite,
Table V, the engine cross-check and the video all compare these; :func:`members` is one
table's rows, :func:`suite` Table IV's: RL at its cap, PID at the tightest cap (the only
one where it balances), LQR at the RL row's cap."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any, Mapping, NamedTuple, Optional

import jax
import jax.numpy as jnp

from .. import paths, registry, results
from ..config import EnvConfig
from ..control import lqr
from ..control.base import Controller
from ..env import BallBeamEnv
from ..policy import load_policy

POLICY_PATH = paths.RL_POLICY  # Table I's full-observation RL row


class Committed(NamedTuple):
    """What the committed files hold, as loaded."""

    rl_env: BallBeamEnv  # the env of the policy's sidecar, its default cap the RL row's
    rl: Controller
    rl_params: Any  # stacked over rl_seeds
    rl_seeds: list
    gains: dict  # {registered name: {cap: params}}, the controllers of the table loaded

    @property
    def rl_cap(self) -> Optional[float]:
        return self.rl_env.cfg.task.v_max


class Member(NamedTuple):
    """One controller as a table row runs it."""

    key: results.RowKey  # the row it makes (key.label: its name; key.controller: its entry)
    controller: Controller
    params: Any
    v_max: Optional[float]
    seeds: Optional[list]  # the RL policy's seeds (params stacked over them); None: one run


def load(table: str, policy_path: Path = POLICY_PATH,
         files: Optional[Mapping[str, Path]] = None) -> Committed:
    """The committed policy, and the parameters of every controller registered for
    ``table`` (its file from ``files`` by name, else its loader's default); a missing or
    corrupt file is one ConfigError."""
    env, ctrl, params, seeds, _ = load_policy(policy_path)
    files = files or {}
    gains = {e.name: e.call("load", *([files[e.name]] if e.name in files else []))
             for e in registry.entries(table) if e.name != "rl"}
    return Committed(env, ctrl, params, list(seeds), gains)


def rl_member(c: Committed) -> Member:
    """The committed policy, all its seeds, at its own cap."""
    return Member(results.RowKey.of("rl", c.rl_env.cfg.task.obs, c.rl_cap), c.rl, c.rl_params,
                  c.rl_cap, c.rl_seeds)


def entry_members(env_cfg: EnvConfig, c: Committed, table: str) -> list[Member]:
    """Every registered controller of ``table`` but RL, at the caps the table takes of it
    (registry.caps), one run each, in registration order."""
    out = []
    for e in registry.entries(table):
        if e.name == "rl":
            continue
        ctrl = e.call("factory", env_cfg.task.dt)
        for cap in registry.caps(e, table, c.gains[e.name], c.rl_cap):
            params = jax.tree_util.tree_map(jnp.asarray, c.gains[e.name][cap])
            out.append(Member(results.RowKey.of(e.name, e.obs, cap), ctrl, params, cap, None))
    return out


def members(env_cfg: EnvConfig, c: Committed, table: str) -> list[Member]:
    """``table``'s rows: RL (all seeds), then every other registered controller of it."""
    return [rl_member(c)] + entry_members(env_cfg, c, table)


def suite(env_cfg: EnvConfig, c: Committed) -> list[Member]:
    """Table IV's rows (registry.ROBUSTNESS): RL, PID at the tightest cap, LQR at the RL
    row's cap (its largest cap where it has none), and any controller registered for it."""
    return members(env_cfg, c, registry.ROBUSTNESS)


# ---- the builtin entries' functions that fit no module of their own ---------------------------
def lqr_controller(dt: float) -> Controller:
    """LQR's controller (registry factories take dt; LQR's law needs none)."""
    return lqr.make_controller()


def lqg_controller(dt: float) -> Controller:
    """LQG's controller (as :func:`lqr_controller`)."""
    return lqr.make_lqg_controller()


def gains_fields(params) -> dict:
    """A PID row's record of its gains: {"gains": {field: value}} (Table V's rows)."""
    return {"gains": {f.name: float(getattr(params, f.name)) for f in dataclasses.fields(params)}}

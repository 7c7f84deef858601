"""The committed controllers, loaded in one place: the RL policy file (every seed), PID's
searched gains and LQR's K per cap (experiments/configs/). The robustness suite, Table V,
the engine cross-check and the video all compare these; :func:`suite` is the three of
Table IV as rows: RL at its cap, PID at the tightest cap (the only one where it
balances), LQR at the RL row's cap."""

from __future__ import annotations

from pathlib import Path
from typing import Any, NamedTuple, Optional

import jax.numpy as jnp

from .. import paths, results
from ..config import ConfigError, EnvConfig
from ..constants import PID_CAPS
from ..control import lqr
from ..control.base import Controller
from ..env import BallBeamEnv
from ..policy import load_policy
from . import lqr_design, pid_search

POLICY_PATH = paths.RL_POLICY  # Table I's full-observation RL row


class Committed(NamedTuple):
    """What the committed files hold, as loaded."""

    rl_env: BallBeamEnv  # the env of the policy's sidecar, its default cap the RL row's
    rl: Controller
    rl_params: Any  # stacked over rl_seeds
    rl_seeds: list
    pid_gains: dict  # {cap: pid.PIDGains}
    lqr_gains: dict  # {cap: K}

    @property
    def rl_cap(self) -> Optional[float]:
        return self.rl_env.cfg.task.v_max


class Member(NamedTuple):
    """One controller as a table row runs it."""

    key: results.RowKey  # the row it makes (key.label: its name)
    controller: Controller
    params: Any
    v_max: Optional[float]
    seeds: Optional[list]  # the RL policy's seeds (params stacked over them); None: one run


def load(policy_path: Path = POLICY_PATH, pid_gains_path: Path = pid_search.GAINS_PATH,
         lqr_gains_path: Path = lqr_design.GAINS_PATH) -> Committed:
    """The committed policy and gains; a missing or corrupt file is one ConfigError."""
    env, ctrl, params, seeds, _ = load_policy(policy_path)
    return Committed(env, ctrl, params, list(seeds), pid_search.load_gains(pid_gains_path),
                     lqr_design.load_gains(lqr_gains_path))


def suite(env_cfg: EnvConfig, c: Committed) -> list[Member]:
    """[RL (all seeds), PID at the tightest cap, LQR at the RL row's cap (its largest cap
    where it has none)]: Table IV's three, in this order."""
    pid_cap = PID_CAPS[0]
    if pid_cap not in c.pid_gains:
        raise ConfigError(f"the PID gains have no v_max {pid_cap:g}: run `make tune-pid`")
    lqr_cap = c.rl_cap if c.rl_cap in c.lqr_gains else max(c.lqr_gains)
    return [
        Member(results.RowKey.of("rl", c.rl_env.cfg.task.obs, c.rl_cap), c.rl, c.rl_params,
               c.rl_cap, c.rl_seeds),
        Member(results.RowKey.of("pid", "pid", pid_cap), pid_search.CONTROLLER(env_cfg.task.dt),
               c.pid_gains[pid_cap], pid_cap, None),
        Member(results.RowKey.of("lqr", "full", lqr_cap), lqr.make_controller(),
               jnp.asarray(c.lqr_gains[lqr_cap]), lqr_cap, None),
    ]

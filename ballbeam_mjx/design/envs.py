"""The envs controllers are designed and compared in. Every controller selects what it
reads from the full observation, so one full-observation env serves them all (LQR, the
robustness suite, Table V's bank, the video); PID is searched and tabulated in the env of
its own observation, as Table I's rows were made."""

from __future__ import annotations

import dataclasses
from typing import Optional

from ..config import EnvConfig
from ..constants import RL_V_MAX
from ..env import BallBeamEnv


def pid_env(env_cfg: EnvConfig) -> BallBeamEnv:
    """The env PID runs in (PID-equivalent observation); the cap is set per run."""
    return BallBeamEnv(dataclasses.replace(env_cfg, task=dataclasses.replace(
        env_cfg.task, obs="pid")))


def full_env(env_cfg: EnvConfig, v_max: Optional[float] = RL_V_MAX) -> BallBeamEnv:
    """The full-observation env with the default cap ``v_max`` (the RL row's unless given;
    the evaluations set each run's cap, so it is only the env's default)."""
    return BallBeamEnv(dataclasses.replace(env_cfg, task=dataclasses.replace(
        env_cfg.task, obs="full", v_max=v_max)))

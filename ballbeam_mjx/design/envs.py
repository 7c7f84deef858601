"""The envs controllers are designed and compared in. Every controller selects what it
reads from the full observation, so one full-observation env serves them all (LQR, the
robustness suite, Table V's bank, the video); PID is searched and tabulated in the env of
its own observation, as Table I's rows were made."""

from __future__ import annotations

import dataclasses
from typing import Optional

from ..cap import VelocityCap
from ..config import EnvConfig
from ..env import BallBeamEnv


def pid_env(env_cfg: EnvConfig) -> BallBeamEnv:
    """The env PID runs in (PID-equivalent observation); the cap is set per run."""
    return BallBeamEnv(dataclasses.replace(env_cfg, task=dataclasses.replace(
        env_cfg.task, obs="pid")))


def full_env(env_cfg: EnvConfig, cap: Optional[VelocityCap] = None) -> BallBeamEnv:
    """The full-observation env with the default cap ``cap`` (None: the settings' own).
    Only the env's default: the evaluations set each run's cap."""
    task = env_cfg.task if cap is None else dataclasses.replace(env_cfg.task, v_max=cap.value)
    return BallBeamEnv(dataclasses.replace(env_cfg, task=dataclasses.replace(task, obs="full")))

"""Controllers designed for sensor noise (Table V), on TRAINING initial states under the
sensors at DESIGN_NOISE (x sensing.NOISE_STD):

- PID with a filtered derivative (control/pid.py): (Kp, Ti, Td, Tf, Te) by the PID gain
  search (design/pid_search.py: the same stages, refinement and objective), per cap; the
  committed PID gains, practically unfiltered and with the textbook Tf = Td / 10, are
  candidates too. Its gains go to experiments/configs/pid_filtered_gains.json;
- LQG (control/lqr.py): Table III's LQR gain per cap on a steady-state Kalman filter of
  the identified model (design/lqr_design.py's gains file), measurement noise from the noise
  model at DESIGN_NOISE, process noise from the identification's one-step residuals.

SensingPreset holds the sizes of ``make sensing`` (this search, the evaluation, the
noise-trained RL's training); experiments/presets.py holds its GPU, CPU and smoke sizes.
"""

from __future__ import annotations

import dataclasses
import functools
from pathlib import Path
from typing import Optional

from .. import paths, results, rpo
from ..config import ConfigError, EnvConfig, EvalConfig
from ..constants import PID_CAPS
from ..control import lqr, pid
from . import lqr_design
from .envs import pid_env
from .pid_search import SearchConfig, search

FILTERED_GAINS_PATH = paths.PID_FILTERED_GAINS
DESIGN_NOISE = 1.0  # the noise scale both designs are made for

# One Controller per dt, so the evaluator's cache (and its compile) is shared across calls.
FILTERED_CONTROLLER = functools.lru_cache(maxsize=8)(pid.make_filtered_controller)


@dataclasses.dataclass(frozen=True)
class FilteredSearchConfig(SearchConfig):
    """The PID search's config for the filtered PID: the box adds the two filter time
    constants (their lower bounds are practically "no filter": 0.18 and 0.06 of dt, and
    never widen); every episode is scored under the sensors at DESIGN_NOISE."""

    tf_range: tuple[float, float] = (0.003, 1.0)  # s, D filter time constant
    te_range: tuple[float, float] = (0.001, 0.3)  # s, e filter
    include: tuple = ()  # set by the design: the committed PID gains
    noise_scale: float = DESIGN_NOISE
    fixed_lower: tuple = ("tf", "te")

    @property
    def box(self) -> dict:
        return dict(super().box, tf=self.tf_range, te=self.te_range)

    def gains(self, cols: dict):
        return pid.FilteredPIDGains.make(cols["kp"], cols["ti"], cols["td"], cols["tf"], cols["te"])

    def controller(self, dt: float):
        return FILTERED_CONTROLLER(dt)


@dataclasses.dataclass(frozen=True)
class SensingPreset:
    """Sizes of the design and the evaluation; experiments/presets.py holds them."""

    search: FilteredSearchConfig  # the filtered PID's search
    episodes: int = 1000  # evaluation episodes
    duration_s: float = 10.0  # of every episode, design and evaluation
    train: Optional[rpo.TrainConfig] = None  # the noise-trained RL's (None: committed files)


def design_filtered_pid(env_cfg: EnvConfig, eval_cfg: EvalConfig, cfg: FilteredSearchConfig,
                        pid_gains: dict, log=print):
    """pid_search.search's (winners, convergence, final config) for the filtered PID on
    episodes of ``eval_cfg``'s duration; the committed PID gains, practically unfiltered
    and with the textbook Tf = Td / 10, are always candidates."""
    tf0, te0 = cfg.tf_range[0], cfg.te_range[0]
    include = tuple((float(g.kp), float(g.ti), float(g.td), tf, te0)
                    for g in (pid_gains[c] for c in sorted(pid_gains))
                    for tf in (tf0, max(tf0, float(g.td) / 10)))
    if cfg.candidates <= len(include):
        raise ConfigError(f"sensing search: {cfg.candidates} candidates, {len(include)} included")
    cfg = dataclasses.replace(cfg, include=include)
    return search(pid_env(env_cfg), cfg, eval_cfg, PID_CAPS, log)


def load_filtered_gains(path: Path = FILTERED_GAINS_PATH) -> dict[float, pid.FilteredPIDGains]:
    """The filtered PID's committed gains per cap (``make sensing`` writes them)."""
    return results.load_per_cap(path, "filtered PID gains", "make sensing", lambda g: (
        pid.FilteredPIDGains.make(g["kp"], g["ti"], g["td"], g["tf"], g["te"])))


def lqg_params(model: lqr.LinearModel, gains: dict) -> dict:
    """LQG's params per cap: each LQR gain K of ``gains`` on the Kalman filter of the
    identified ``model`` designed for DESIGN_NOISE."""
    return {c: lqr.lqg_params(model, gains[c], DESIGN_NOISE) for c in sorted(gains)}


def load_lqg(path: Path = lqr_design.GAINS_PATH) -> dict:
    """LQG's params per cap from the LQR gains file (its K and its identified model)."""
    return lqg_params(lqr_design.load_model(path), lqr_design.load_gains(path))


def lqg_fields(params) -> dict:
    """What an LQG row records of its design: the noise its Kalman filter assumes."""
    return {"design_noise": DESIGN_NOISE}

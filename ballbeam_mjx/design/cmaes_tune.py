"""CMA-ES over the PID's log gains: a second parameter-space tuner beside the gain search
(design/pid_search.py), so that "the best PID" is what two independent optimisers find, not
one search's luck.

Per cap and per start (the hand-tuned gains, the search box's centre, the search's winner),
one CMA-ES (the ``cmaes`` package) walks (log Kp, log Ti, log Td) on the search's own
objective (pid_search.score) and its own training episodes (the last rung's: seed
PID_SEARCH_SEEDS[1], ``episodes_stage2`` of them), for at least the search's
candidate-episode budget per cap (pid_search.episodes_per_cap). Every candidate of one
generation, of every start and cap, is scored in one vmapped batch, as the search scores
its rungs. Bounds: the search's box widened once on each side by pid_search.WIDEN (how far
the search itself may widen in one step), so a start near a bound can still cross it.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Optional

import numpy as np

from ..constants import PID_SEARCH_SEEDS
from . import pid_search
from .pid_search import SearchConfig

PATH = pid_search.GAINS_PATH.with_name("pid_cmaes_gains.json")  # make tune-pid-cmaes-gpu
TUNER = "CMA-ES"
# RL-PID's and CMA-ES's starts, by the names the result files and the report use.
HAND, CENTRE, SEARCHED = "hand-tuned", "box centre", "searched"


@dataclasses.dataclass(frozen=True)
class CMAConfig:
    """One CMA-ES run per (start, cap); experiments/presets.py holds the GPU, CPU and smoke
    sizes. ``search`` is the gain search whose box, objective, episodes and budget it
    matches; ``generations`` None: the fewest that spend at least the search's budget."""

    search: SearchConfig = SearchConfig()
    popsize: int = 8  # CMA-ES's default for 3 parameters is 4 + 3 ln 3 = 7
    sigma0: float = 0.5  # the first step, in log units (a factor of about 1.6)
    generations: Optional[int] = None
    caps: tuple = (0.1, 0.3, 0.5)
    seed: int = 0

    @property
    def episodes(self) -> int:
        """The search's last-rung (and refinement) training episodes: the same set."""
        return self.search.episodes_stage2


def generations(cfg: CMAConfig) -> int:
    """Generations per (start, cap): at least the search's candidate-episodes per cap."""
    if cfg.generations is not None:
        return cfg.generations
    return max(1, math.ceil(pid_search.episodes_per_cap(cfg.search) / (cfg.popsize * cfg.episodes)))


def log_bounds(cfg: CMAConfig) -> np.ndarray:
    """[[lo, hi]] per gain (box order) in log units: the search's box widened by WIDEN."""
    return np.log([[lo / pid_search.WIDEN, hi * pid_search.WIDEN]
                   for lo, hi in cfg.search.box.values()])


def _score(env, cfg: CMAConfig, eval_cfg, points: np.ndarray, cap_of: np.ndarray,
           batch: int) -> np.ndarray:
    """The search's objective of gains ``points`` [n, 3] (box order) at caps ``cap_of`` on
    its training episodes, in batches of ``batch`` (one compiled shape for every call)."""
    names = list(cfg.search.box)
    gains = cfg.search.gains({k: points[:, i] for i, k in enumerate(names)})
    return pid_search._score_many(env, gains, np.asarray(cap_of, np.float32), PID_SEARCH_SEEDS[1],
                                  cfg.episodes, eval_cfg, batch, cfg.search)


def batch_size(cfg: CMAConfig, n_starts: int) -> int:
    """Candidates per generation: every start's and cap's population at once."""
    return n_starts * len(cfg.caps) * cfg.popsize


def hand_start(env, cfg: CMAConfig, eval_cfg, batch: int, log=print) -> dict:
    """{cap: gains} of the hand-tuning grid (pid_search.hand_grid) scored on the tuner's
    episodes, the best per cap: the hand-tuned start when pid_hand_gains.json is absent."""
    grid = np.asarray(pid_search.hand_grid(), float)
    pts = np.tile(grid, (len(cfg.caps), 1))
    cap_of = np.repeat(cfg.caps, len(grid))
    s = _score(env, cfg, eval_cfg, pts, cap_of, batch).reshape(len(cfg.caps), len(grid))
    log(f"  hand grid ({len(grid)} points) scored on {cfg.episodes} training episodes per cap")
    return {c: tuple(grid[int(np.argmax(s[i]))]) for i, c in enumerate(cfg.caps)}


def tune(env, cfg: CMAConfig, eval_cfg, starts: dict, log=print) -> dict:
    """CMA-ES from every start at every cap of ``cfg.caps``; ``starts`` maps a start's name
    to {cap: (kp, ti, td)}. Returns {cap: {start: result}}, each result the best gains
    found, their objective, the candidates and candidate-episodes spent and the convergence
    (best objective so far after each generation, with its candidate-episode count)."""
    from cmaes import CMA  # lazy: only this tuner needs the package

    keys = [(s, c) for s in starts for c in cfg.caps]
    opt = {(s, c): CMA(mean=np.log(np.asarray(starts[s][c], float)), sigma=cfg.sigma0,
                       bounds=log_bounds(cfg), seed=cfg.seed, population_size=cfg.popsize)
           for s, c in keys}
    best = {k: (-np.inf, None) for k in keys}
    curve = {k: [] for k in keys}
    n_gen, batch = generations(cfg), batch_size(cfg, len(starts))
    for g in range(n_gen):
        xs = {k: [opt[k].ask() for _ in range(cfg.popsize)] for k in keys}
        pts = np.exp(np.concatenate([xs[k] for k in keys]))
        cap_of = np.repeat([c for _, c in keys], cfg.popsize)
        scores = _score(env, cfg, eval_cfg, pts, cap_of, batch).reshape(len(keys), cfg.popsize)
        for i, k in enumerate(keys):
            opt[k].tell([(x, -float(v)) for x, v in zip(xs[k], scores[i])])  # CMA minimises
            j = int(np.argmax(scores[i]))
            if scores[i, j] > best[k][0]:
                best[k] = (float(scores[i, j]), tuple(float(v) for v in np.exp(xs[k][j])))
            curve[k].append([(g + 1) * cfg.popsize * cfg.episodes, best[k][0]])
        log(f"  CMA-ES generation {g + 1}/{n_gen}: {len(pts)} candidates x {cfg.episodes} "
            f"episodes; best " + ", ".join(f"{s} {best[(s, c)][0]:.2f}" for s, c in keys))
    out = {}
    for s, c in keys:
        score_, gains = best[(s, c)]
        out.setdefault(f"{c:g}", {})[s] = {
            "start": dict(zip(cfg.search.box, map(float, starts[s][c]))),
            "gains": dict(zip(cfg.search.box, gains)), "objective": score_,
            "candidates": n_gen * cfg.popsize,
            "candidate_episodes": n_gen * cfg.popsize * cfg.episodes,
            "convergence": curve[(s, c)]}
    return out


def best_of_starts(found: dict) -> dict:
    """{cap: (start, result)}: per cap the start whose run found the best objective."""
    return {cap: max(runs.items(), key=lambda kv: kv[1]["objective"]) for cap, runs in found.items()}

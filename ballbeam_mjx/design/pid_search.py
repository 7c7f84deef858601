"""The PID gain search (Table I's PID rows come from its winners; ``make tune-pid`` runs it).

The paper tuned by hand; we search, so that no one can call the PID under-tuned. For each
velocity cap, (Kp, Ti, Td) candidates drawn log-uniformly over a wide box (Kp 0.5-1024,
Ti 0.1-100 s, Td 5 ms-4 s, plus the prototype's best, Kp=8, Ti=Td=1 s) are evaluated in
parallel (vmap) on TRAINING initial states (seeds disjoint from the evaluation seed); the
best are re-scored on 1000 other training episodes and refined locally around the best
(log-normal steps, halving each round). A winner within 5% of a bound (in log range) widens
the box on that side and the search runs again. The winner per cap is committed as config
(experiments/configs/pid_gains.json, with its distance to each bound and the convergence,
plotted beside it) and only then evaluated on the evaluation set.

Objective (stated, fixed): score = SR% - FR% - 0.1 * CONT_s, i.e. success first, failures
count against it, and among equals the one that settles sooner (at most 1 point).

The search is generic over the gains it tunes: a SearchConfig names its box (``box``), how
a column per gain becomes the controller's params (``gains``), the controller
(``controller``), points always tried (``include``), lower bounds that mean "off" and never
widen (``fixed_lower``), and the sensor noise every episode is scored under
(``noise_scale``). The filtered PID of Table V (design/sensor_noise.py) is a subclass.
"""

from __future__ import annotations

import dataclasses
import functools
import time
from pathlib import Path
from typing import Optional

import jax
import jax.numpy as jnp
import numpy as np

from .. import paths, results
from ..config import EvalConfig
from ..constants import PID_CAPS, PID_SEARCH_SEEDS
from ..control import pid
from ..env import BallBeamEnv
from ..evaluate import Disturbance, evaluate, summarize

GAINS_PATH = paths.PID_GAINS
# The hand-tuned gains (RL-PID's start beside the searched ones: the paper's H1 is RL's
# optimisation against manual tuning): the winners of the coarse grid a person tuning by
# hand would try, 3 values of each gain a factor 4 apart around the prototype's best point
# (docs/task.md, PID), scored as the search scores (presets.PID_SEARCH["hand"]).
HAND_GAINS_PATH = paths.PID_HAND_GAINS
HAND_GRID = {"kp": (2.0, 8.0, 32.0), "ti": (0.25, 1.0, 4.0), "td": (0.25, 1.0, 4.0)}  # s for Ti, Td


def hand_grid() -> tuple:
    """The 27 points of HAND_GRID (box order: Kp, Ti, Td)."""
    return tuple((kp, ti, td) for kp in HAND_GRID["kp"] for ti in HAND_GRID["ti"]
                 for td in HAND_GRID["td"])


@dataclasses.dataclass(frozen=True)
class SearchConfig:
    """The search's size and box; experiments/presets.py holds the GPU, CPU and smoke sizes."""

    candidates: int = 4096
    episodes_stage1: int = 256
    finalists: int = 32
    episodes_stage2: int = 1000
    refine_rounds: int = 3  # local refinement around the best, on stage 2's episodes
    refine_candidates: int = 48  # per cap and round
    refine_sigma: float = 0.25  # log-space step of the first round; halved each round
    chunk: int = 512  # candidates per compiled call (memory)
    kp_range: tuple[float, float] = (0.5, 1024.0)
    ti_range: tuple[float, float] = (0.1, 100.0)  # s
    td_range: tuple[float, float] = (0.005, 4.0)  # s
    seed: int = 0
    # The prototype's best point on a 27-point grid (docs/task.md, PID) is always a candidate.
    include: tuple = ((8.0, 1.0, 1.0),)  # points (in box order) always among the candidates
    noise_scale: float = 0.0  # sensor noise (x sensing.NOISE_STD) of every scored episode
    fixed_lower: tuple = ()  # gains whose lower bound means "off": never widened
    max_widen: int = 3  # times the box may widen and the search run again (0: never)
    # Successive halving: ((candidates, episodes), ...) per rung, each rung scoring the best
    # of the one before on more episodes (the first rung: every candidate; the last: stage
    # 2's episodes, which the refinement scores on too). () is the two-stage grid
    # ((candidates, episodes_stage1), (finalists, episodes_stage2)).
    rungs: tuple = ()

    @property
    def box(self) -> dict:
        return {"kp": self.kp_range, "ti": self.ti_range, "td": self.td_range}

    def gains(self, cols: dict):
        """The controller's params from one column per gain of ``box``."""
        return pid.PIDGains.make(cols["kp"], cols["ti"], cols["td"])

    def controller(self, dt: float):
        return CONTROLLER(dt)


def stage_plan(cfg: SearchConfig) -> tuple:
    """The rungs the search scores: ``cfg.rungs``, or the two-stage grid's two."""
    plan = cfg.rungs or ((cfg.candidates, cfg.episodes_stage1),
                         (cfg.finalists, cfg.episodes_stage2))
    ns = [n for n, _ in plan]
    if ns[0] != cfg.candidates or plan[-1][1] != cfg.episodes_stage2 or ns != sorted(ns, reverse=True):
        raise ValueError(f"search rungs {plan!r}: the first must score all {cfg.candidates} "
                         f"candidates, the last on {cfg.episodes_stage2} episodes, fewer each rung")
    return tuple(plan)


def episodes_per_cap(cfg: SearchConfig) -> int:
    """What the search costs per cap: candidate-episodes of every rung and refinement round."""
    return (sum(n * e for n, e in stage_plan(cfg))
            + cfg.refine_rounds * cfg.refine_candidates * cfg.episodes_stage2)


def box_centre(cfg: Optional[SearchConfig] = None) -> tuple[float, ...]:
    """The search box's geometric centre, gain by gain (box order): a start that favours
    no region of the box (RL-PID's neutral start, experiments/ablation.py)."""
    box = (cfg or SearchConfig()).box
    return tuple(float(np.sqrt(lo * hi)) for lo, hi in box.values())


BOUND_MARGIN = 0.05  # a winner this close to a bound (fraction of the log range) widens the box
WIDEN = 4.0  # ... by this factor on that side, and the search runs again (cfg.max_widen times at most)


def score(summary: dict) -> float:
    return summary["SR"] - summary["FR"] - 0.1 * summary["CONT_s"]


def candidates(cfg: SearchConfig):
    """``cfg.include``, then log-uniform draws in the box (one gain after the other)."""
    rng = np.random.default_rng(cfg.seed)
    n = cfg.candidates - len(cfg.include)
    cols = {}
    for i, (k, (lo, hi)) in enumerate(cfg.box.items()):
        drawn = np.exp(rng.uniform(np.log(lo), np.log(hi), n))
        cols[k] = np.r_[[float(p[i]) for p in cfg.include], drawn]
    return cfg.gains(cols)


def bound_distance(gains: dict, cfg: SearchConfig) -> dict:
    """Each gain's distance to its lower and upper bound, as a fraction of the log range."""
    out = {}
    for k, (lo, hi) in cfg.box.items():
        f = (np.log(gains[k]) - np.log(lo)) / (np.log(hi) - np.log(lo))
        out[k] = [float(f), float(1.0 - f)]
    return out


def _near_bounds(found: dict, cfg: SearchConfig) -> dict:
    """{gain: (widen low?, widen high?)} for gains some winner has within BOUND_MARGIN."""
    near = {}
    for g in found.values():
        for k, (d_lo, d_hi) in g["bound_distance"].items():
            lo, hi = near.get(k, (False, False))
            near[k] = (lo or (d_lo < BOUND_MARGIN and k not in cfg.fixed_lower),
                       hi or d_hi < BOUND_MARGIN)
    return {k: v for k, v in near.items() if any(v)}


def widened(cfg: SearchConfig, near: dict) -> SearchConfig:
    kw = {}
    for k, (lo_hit, hi_hit) in near.items():
        lo, hi = cfg.box[k]
        kw[f"{k}_range"] = (lo / WIDEN if lo_hit else lo, hi * WIDEN if hi_hit else hi)
    return dataclasses.replace(cfg, **kw)


def _score_many(env: BallBeamEnv, gains, caps: np.ndarray, seed: int, episodes: int,
                eval_cfg: EvalConfig, chunk: int, search_cfg: SearchConfig) -> np.ndarray:
    """Score of every (gains, cap) pair on training initial states, in chunks of one shape
    (under the search's sensor noise, if any: the same noise keys for every candidate)."""
    ctrl = search_cfg.controller(env.cfg.task.dt)
    dist = (Disturbance.make(noise_scale=search_cfg.noise_scale)
            if search_cfg.noise_scale > 0 else None)
    cfg = dataclasses.replace(eval_cfg, seed=seed, episodes=episodes)
    n = caps.shape[0]
    out = []
    for start in range(0, n, chunk):
        idx = np.minimum(np.arange(start, start + chunk), n - 1)  # pad with the last one
        part = jax.tree_util.tree_map(lambda x: x[idx], gains)
        m = jax.device_get(evaluate(env, ctrl, part, cfg, batch_params=True, v_max=caps[idx],
                                    disturbance=dist)[0])
        for i in range(min(chunk, n - start)):
            out.append(score(summarize({k: v[i] for k, v in m.items()})))
    return np.asarray(out)


def _refine(env, cfg: SearchConfig, eval_cfg, caps, pool: dict, log) -> None:
    """Local refinement: each round samples around the cap's best few (log-normal steps,
    halving), scores them on stage 2's episodes, and adds them to ``pool``, per cap a list
    of (score, *gains in box order) on those episodes."""
    rng = np.random.default_rng(cfg.seed + 1)
    names = list(cfg.box)
    lo = np.log([cfg.box[k][0] for k in names])
    hi = np.log([cfg.box[k][1] for k in names])
    for r in range(cfg.refine_rounds):
        t0, sigma, pts = time.time(), cfg.refine_sigma / 2 ** r, []
        for cap in caps:
            best = np.log([p[1:] for p in sorted(pool[cap], reverse=True)[:4]])
            centre = best[rng.integers(0, len(best), cfg.refine_candidates)]
            pts.append(np.clip(centre + rng.normal(0, sigma, centre.shape), lo, hi))
        pts = np.exp(np.concatenate(pts))
        cap_of = np.repeat(np.asarray(caps, np.float32), cfg.refine_candidates)
        scores = _score_many(env, cfg.gains({k: pts[:, i] for i, k in enumerate(names)}), cap_of,
                             PID_SEARCH_SEEDS[1], cfg.episodes_stage2, eval_cfg,
                             min(cfg.chunk, len(cap_of)), cfg)
        for p, sc, cap in zip(pts, scores, np.repeat(caps, cfg.refine_candidates)):
            pool[cap].append((float(sc), *map(float, p)))
        log(f"  refinement {r + 1}/{cfg.refine_rounds}: {len(cap_of)} candidates, step "
            f"{sigma:.3f} (log) in {time.time() - t0:.1f} s")


def _stages(env, cfg: SearchConfig, eval_cfg, caps, log):
    """The rungs of :func:`stage_plan`: (first rung's scores [caps, candidates], pool per cap
    of (score, *gains) on the last rung's episodes). Each rung keeps, per cap, the best of
    the one before; every rung but the last scores on the stage-1 seed's episodes, the last
    on stage 2's (the refinement's too). The two-stage grid is the plan of two rungs."""
    cand, plan, k = candidates(cfg), stage_plan(cfg), len(caps)
    ranked = np.tile(np.arange(cfg.candidates), (k, 1))  # per cap, best first after a rung
    first = None
    for r, (n, episodes) in enumerate(plan):
        t0, keep = time.time(), ranked[:, :n]
        last = r == len(plan) - 1
        params = jax.tree_util.tree_map(lambda x: np.asarray(x)[keep.ravel()], cand)
        cap_of = np.repeat(np.asarray(caps, np.float32), n)
        s = _score_many(env, params, cap_of, PID_SEARCH_SEEDS[1 if last else 0], episodes,
                        eval_cfg, min(cfg.chunk, len(cap_of)), cfg).reshape(k, n)
        first = s if first is None else first
        ranked = np.take_along_axis(keep, np.argsort(-s, axis=1), 1)
        log(f"  rung {r + 1}/{len(plan)}: {n} candidates x {k} caps x {episodes} episodes "
            f"in {time.time() - t0:.1f} s")
    # The last rung's scores in the order it scored them (the convergence curve's order).
    pool = {cap: [(float(s[c, j]), *(float(getattr(cand, g)[keep[c, j]]) for g in cfg.box))
                  for j in range(keep.shape[1])] for c, cap in enumerate(caps)}
    return first, pool


def search_once(env: BallBeamEnv, cfg: SearchConfig, eval_cfg: EvalConfig, caps=PID_CAPS,
                log=print) -> tuple[dict, dict]:
    """Random search, finalists on more episodes, local refinement, for every cap at once:
    ({cap: winner}, {cap: best score so far per candidate evaluated}, the convergence)."""
    s1, pool = _stages(env, cfg, eval_cfg, caps, log)
    _refine(env, cfg, eval_cfg, caps, pool, log)
    found, curves = {}, {}
    for c, cap in enumerate(caps):
        score_, *values = max(pool[cap])
        g = dict(zip(cfg.box, values), train_score=score_)
        found[f"{cap:g}"] = dict(g, bound_distance=bound_distance(g, cfg))
        stage2 = [p[0] for p in pool[cap]]  # finalists, then each refinement round
        curves[f"{cap:g}"] = {"stage1": np.maximum.accumulate(s1[c]).tolist(),
                              "stage2_and_refinement": np.maximum.accumulate(stage2).tolist()}
        log(f"  v_max {cap:g}: " + " ".join(f"{k}={v:.4g}" for k, v in zip(cfg.box, values))
            + f" (train score {score_:.2f})")
    return found, curves


def search(env: BallBeamEnv, cfg: SearchConfig, eval_cfg: EvalConfig, caps=PID_CAPS,
           log=print) -> tuple[dict, dict, SearchConfig]:
    """:func:`search_once`, widening the box and searching again while a winner lies within
    BOUND_MARGIN of a bound: (winners, convergence, the final box's config)."""
    for attempt in range(cfg.max_widen + 1):
        found, curves = search_once(env, cfg, eval_cfg, caps, log)
        near = _near_bounds(found, cfg)
        if not near or attempt == cfg.max_widen:
            return found, curves, cfg
        cfg = widened(cfg, near)
        log(f"  a winner is within {BOUND_MARGIN:.0%} of a bound ({sorted(near)}): widened to "
            f"{cfg.box}, searching again")
    raise AssertionError("unreachable")


def load_gains(path: Path = GAINS_PATH) -> dict[float, pid.PIDGains]:
    """Committed gains per cap, with a clear error if the file is missing or corrupt."""
    return results.load_per_cap(path, "PID gains", "make tune-pid", _parse)


def _parse(g: dict) -> pid.PIDGains:
    return pid.PIDGains.make(g["kp"], g["ti"], g["td"])


def row_gains(row: dict) -> pid.PIDGains:
    """The gains a PID result row ran with (its "gains"): what ``make eval`` rebuilds."""
    return _parse(row["gains"])


# One Controller per dt, so the evaluator's cache (and its compile) is shared across calls.
CONTROLLER = functools.lru_cache(maxsize=8)(pid.make_controller)



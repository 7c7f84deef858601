"""PID gain search (``make tune-pid``) and the PID rows of Table I.

The paper tuned by hand; we search. For each velocity cap, (Kp, Ti, Td) candidates drawn
log-uniformly over wide ranges (plus the prototype's best, Kp=8, Ti=Td=1 s) are evaluated
in parallel (vmap) on TRAINING initial states (seeds disjoint from the evaluation seed).
The best few are re-scored on more training episodes; the winner per cap is committed as
config (experiments/configs/pid_gains.json) and only then evaluated on the evaluation set.

Objective (stated, fixed): score = SR% - FR% - 0.1 * CONT_s, i.e. success first, failures
count against it, and among equals the one that settles sooner (at most 1 point).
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

from .. import results
from ..config import REPO_ROOT, EnvConfig, EvalConfig
from ..constants import PID_CAPS, PID_SEARCH_SEEDS
from ..control import pid
from ..env import BallBeamEnv
from ..evaluate import evaluate, summarize

GAINS_PATH = REPO_ROOT / "experiments" / "configs" / "pid_gains.json"


@dataclasses.dataclass(frozen=True)
class SearchConfig:
    """The search's size and box; experiments/presets.py holds the GPU, CPU and smoke sizes."""

    candidates: int = 4096
    episodes_stage1: int = 128
    finalists: int = 64
    episodes_stage2: int = 1000
    chunk: int = 512  # candidates per compiled call (memory)
    kp_range: tuple[float, float] = (0.5, 64.0)
    ti_range: tuple[float, float] = (0.1, 30.0)  # s
    td_range: tuple[float, float] = (0.02, 4.0)  # s
    seed: int = 0


def score(summary: dict) -> float:
    return summary["SR"] - summary["FR"] - 0.1 * summary["CONT_s"]


def candidates(cfg: SearchConfig) -> pid.PIDGains:
    rng = np.random.default_rng(cfg.seed)

    def logu(lo_hi):
        lo, hi = np.log(lo_hi[0]), np.log(lo_hi[1])
        return np.exp(rng.uniform(lo, hi, cfg.candidates - 1))

    kp, ti, td = logu(cfg.kp_range), logu(cfg.ti_range), logu(cfg.td_range)
    # The prototype's best point on a 27-point grid (SPEC section 2) is always a candidate.
    return pid.PIDGains.make(np.r_[8.0, kp], np.r_[1.0, ti], np.r_[1.0, td])


def _stack(gains_list) -> pid.PIDGains:
    return jax.tree_util.tree_map(lambda *x: jnp.stack(x), *gains_list)


def _score_many(env: BallBeamEnv, gains, caps: np.ndarray, seed: int, episodes: int,
                eval_cfg: EvalConfig, chunk: int, ctrl, disturbance=None) -> np.ndarray:
    """Score of every (gains, cap) pair on training initial states, in chunks of one shape."""
    cfg = dataclasses.replace(eval_cfg, seed=seed, episodes=episodes)
    n = caps.shape[0]
    out = []
    for start in range(0, n, chunk):
        idx = np.minimum(np.arange(start, start + chunk), n - 1)  # pad with the last one
        part = jax.tree_util.tree_map(lambda x: x[idx], gains)
        m = jax.device_get(evaluate(env, ctrl, part, cfg, batch_params=True, v_max=caps[idx],
                                    disturbance=disturbance)[0])
        for i in range(min(chunk, n - start)):
            out.append(score(summarize({k: v[i] for k, v in m.items()})))
    return np.asarray(out)


def search(env: BallBeamEnv, cfg: SearchConfig, eval_cfg: EvalConfig, caps=PID_CAPS,
           log=print, cand=None, controller=None, disturbance=None) -> dict:
    """Two-stage search for every cap at once (one compiled program for all caps).

    Any gain pytree searches the same way: ``cand`` (a stacked gains dataclass, default the
    PID box of ``cfg``) through ``controller`` (default the PID), every episode under
    ``disturbance`` if given (e.g. sensor noise). Returns per cap the winner's fields and
    its stage-1 and stage-2 scores."""
    cand = candidates(cfg) if cand is None else cand
    ctrl = CONTROLLER(env.cfg.task.dt) if controller is None else controller
    n = jax.tree_util.tree_leaves(cand)[0].shape[0]
    tile = lambda g, k: jax.tree_util.tree_map(lambda x: jnp.tile(x, k), g)
    t0 = time.time()
    caps1 = np.repeat(np.asarray(caps, np.float32), n)
    s1 = _score_many(env, tile(cand, len(caps)), caps1, PID_SEARCH_SEEDS[0], cfg.episodes_stage1,
                     eval_cfg, cfg.chunk, ctrl, disturbance).reshape(len(caps), n)
    log(f"  stage 1: {n} candidates x {len(caps)} caps x {cfg.episodes_stage1} episodes "
        f"in {time.time() - t0:.1f} s")
    top = np.argsort(-s1, axis=1)[:, :cfg.finalists]  # [caps, finalists]
    fin = jax.tree_util.tree_map(lambda x: x[top.ravel()], cand)
    caps2 = np.repeat(np.asarray(caps, np.float32), cfg.finalists)
    t1 = time.time()
    s2 = _score_many(env, fin, caps2, PID_SEARCH_SEEDS[1], cfg.episodes_stage2, eval_cfg,
                     min(cfg.chunk, caps2.shape[0]), ctrl, disturbance).reshape(len(caps), cfg.finalists)
    log(f"  stage 2: {cfg.finalists} finalists x {len(caps)} caps x {cfg.episodes_stage2} "
        f"episodes in {time.time() - t1:.1f} s")
    found = {}
    for c, cap in enumerate(caps):
        b = int(np.argmax(s2[c]))
        j = c * cfg.finalists + b
        winner = {f.name: float(getattr(fin, f.name)[j]) for f in dataclasses.fields(fin)}
        found[f"{cap:g}"] = dict(winner, train_score=float(s2[c, b]),
                                 stage1_score=float(s1[c, top[c, b]]))
        log(f"  v_max {cap:g}: " + " ".join(f"{k}={v:.4g}" for k, v in winner.items())
            + f" (train score {s2[c, b]:.2f})")
    return found


def load_gains(path: Path = GAINS_PATH) -> dict[float, pid.PIDGains]:
    """Committed gains per cap, with a clear error if the file is missing or corrupt."""
    return results.load_per_cap(path, "PID gains", "make tune-pid",
                                lambda g: pid.PIDGains.make(g["kp"], g["ti"], g["td"]))


CONTROLLER = functools.lru_cache(maxsize=8)(pid.make_controller)


def pid_env(env_cfg: EnvConfig) -> BallBeamEnv:
    """The env PID runs in (PID-equivalent observation); the cap is set per run."""
    return BallBeamEnv(dataclasses.replace(env_cfg, task=dataclasses.replace(
        env_cfg.task, obs_mode="pid")))


def pid_rows(env_cfg: EnvConfig, gains: dict[float, pid.PIDGains], eval_cfg: EvalConfig):
    """Every cap's gains on the evaluation set in one batched call: (rows, traces per cap)."""
    env = pid_env(env_cfg)
    caps = sorted(gains)
    per_ep, tr = evaluate(env, CONTROLLER(env.cfg.task.dt), _stack([gains[c] for c in caps]),
                          eval_cfg, keep_traces=True, batch_params=True,
                          v_max=np.asarray(caps, np.float32))
    rows, traces = [], {}
    for i, cap in enumerate(caps):
        g = gains[cap]
        rows.append(results.make_row(
            results.row_name("pid", cap), "pid", "pid", cap, [0],
            [summarize({k: v[i] for k, v in per_ep.items()})],
            gains={"kp": float(g.kp), "ti": float(g.ti), "td": float(g.td)}))
        traces[cap] = jax.tree_util.tree_map(lambda x: np.asarray(x[i]), tr)
    return rows, traces


def example_episode(e) -> int:
    """The evaluation episode the figures show: the one whose ball starts farthest out
    (``e``: error traces [episodes, T+1]; the initial states are the same for everyone)."""
    return int(np.argmax(np.abs(np.asarray(e)[:, 0])))


def run(cfg: SearchConfig, preset: str, env_cfg: EnvConfig, eval_cfg: EvalConfig,
        gains_path: Path = GAINS_PATH, table_path: Optional[Path] = None,
        fig_path: Optional[Path] = None, log=print) -> dict:
    """``make tune-pid``: search (``preset`` names ``cfg`` in the gains file), commit the
    winners as config, then their Table I rows on the evaluation set and the figure."""
    table_path = table_path or results.RESULTS_DIR / "table1.json"
    fig_path = fig_path or results.RESULTS_DIR / "pid_timeseries.png"
    t0 = time.time()
    log(f"PID search over v_max in {PID_CAPS} m/s ({preset} preset)")
    found = search(pid_env(env_cfg), cfg, eval_cfg, PID_CAPS, log)
    prov = results.provenance({"search": cfg, "env": env_cfg, "eval": eval_cfg},
                              time.time() - t0, seeds=list(PID_SEARCH_SEEDS))
    results.atomic_write_json(gains_path, {
        "gains": found, "objective": "SR% - FR% - 0.1*CONT_s on training initial states",
        "preset": preset, "provenance": prov})
    rows, traces = pid_rows(env_cfg, load_gains(gains_path), eval_cfg)
    prov = results.provenance({"search": cfg, "env": env_cfg, "eval": eval_cfg},
                              time.time() - t0, seeds=[0])
    results.write_table(table_path, "table1", rows, eval_cfg, env_cfg.task.p_g, prov)
    k = example_episode(traces[PID_CAPS[0]]["e"])
    from .plots import timeseries
    timeseries([(f"PID, |v_rz| <= {cap:g} m/s", jax.tree_util.tree_map(lambda x: x[k], traces[cap]))
                for cap in sorted(traces)], env_cfg.task.dt, fig_path,
               f"PID on evaluation episode {k} (p_b0 = {traces[PID_CAPS[0]]['e'][k, 0] + env_cfg.task.p_g:.3f} m)")
    log(results.format_table(rows))
    return {"rows": rows, "gains": found}

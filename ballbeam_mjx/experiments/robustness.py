"""``make robustness``: full-observation RL, the best PID and LQR under perturbations.

The controllers are the registry's for this table (design.controllers.suite). Each runs
ALL conditions in one compiled program (experiments/conditions.py, the machinery Table V
shares). The controllers keep their nominal gains and parameters; the low-level SE(3)
controller is the same (its integrator absorbs load changes).
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Optional

from .. import registry, results
from ..config import EnvConfig, EvalConfig
from ..design.controllers import load, suite
from . import plots
from .conditions import Condition, Run, evaluate_conditions, grid_rows, sensors, sr_grid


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
    sensors("obs noise x0.1", 0.1),
    sensors("obs noise x1", 1.0),
    sensors("latency 1 step", 0.0, delay=1),
)


def run(env_cfg: EnvConfig, eval_cfg: EvalConfig, table_path: Path, fig_path: Optional[Path],
        policy_path: Path, pid_gains_path: Path, lqr_gains_path: Path, conds=CONDITIONS,
        log=print) -> dict:
    t0 = time.time()
    rows = []
    files = {"pid": pid_gains_path, "lqr": lqr_gains_path}
    members = suite(env_cfg, load(registry.ROBUSTNESS, policy_path, files))
    for key, ctrl, params, cap, seeds in members:
        t1 = time.time()
        caps = cap if seeds is None else [cap] * len(seeds)
        per_ep = evaluate_conditions(env_cfg, ctrl, params, caps, eval_cfg, conds,
                                     runs=seeds is not None)
        if seeds is None:
            per_ep = {k: v[None] for k, v in per_ep.items()}
        log(f"  {key.label}: {len(conds)} conditions x {eval_cfg.episodes} episodes"
            f" x {per_ep['SR'].shape[0]} run(s) in {time.time() - t1:.1f} s")
        rows += grid_rows([Run(key, seed=s) for s in seeds or [0]], per_ep, conds)
    prov = results.provenance({"env": env_cfg, "eval": eval_cfg,
                               "conditions": [dataclasses.asdict(c) for c in conds],
                               "policy": str(policy_path), "pid_gains": str(pid_gains_path),
                               "lqr_gains": str(lqr_gains_path)}, time.time() - t0)
    doc = results.write_table(table_path, "table4", rows, eval_cfg, env_cfg.task.p_g, prov,
                              replace_all=True)
    labels, sr = sr_grid(rows)
    if fig_path is not None:
        plots.heatmap(labels, [c.name for c in conds], sr, fig_path,
                      f"Robustness: SR (%) on {eval_cfg.episodes} episodes x {eval_cfg.duration_s:g} s")
    log(results.format_grid(labels, [c.name for c in conds], sr))
    return doc

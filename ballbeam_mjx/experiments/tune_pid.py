"""``make tune-pid``: the PID gain search per cap (design/pid_search.py), its winners
committed as config (experiments/configs/pid_gains.json, with each winner's distance to
the bounds and the convergence, plotted beside it), and only then Table I's PID rows on the
evaluation set and the figure."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Optional

import jax
import jax.numpy as jnp
import numpy as np

from .. import results
from ..config import EnvConfig, EvalConfig
from ..constants import PID_CAPS, PID_SEARCH_SEEDS, SPREAD_EVAL_SEEDS
from ..control import pid
from ..design.envs import pid_env
from ..design.pid_search import (BOUND_MARGIN, CONTROLLER, GAINS_PATH, SearchConfig,
                                 episodes_per_cap, load_gains, search, stage_plan)
from ..evaluate import evaluate, example_episode, on_other_sets, summarize
from . import plots


def _stack(gains_list) -> pid.PIDGains:
    return jax.tree_util.tree_map(lambda *x: jnp.stack(x), *gains_list)


def pid_rows(env_cfg: EnvConfig, gains: dict[float, pid.PIDGains], eval_cfg: EvalConfig,
             spread_seeds=SPREAD_EVAL_SEEDS):
    """Every cap's gains on the evaluation set in one batched call: (rows, traces per cap).
    Each row carries its intervals over the episodes and its values on the further
    evaluation sets of ``spread_seeds`` (results.key_row)."""
    env = pid_env(env_cfg)
    caps = sorted(gains)
    ctrl, stacked = CONTROLLER(env.cfg.task.dt), _stack([gains[c] for c in caps])
    v_max = np.asarray(caps, np.float32)
    per_ep, tr = evaluate(env, ctrl, stacked, eval_cfg, keep_traces=True, batch_params=True,
                          v_max=v_max)
    per_ep = jax.tree_util.tree_map(np.asarray, per_ep)
    others = on_other_sets(env, ctrl, stacked, eval_cfg, spread_seeds, True, v_max)
    rows, traces = [], {}
    for i, cap in enumerate(caps):
        g, ep = gains[cap], {k: v[i] for k, v in per_ep.items()}
        rows.append(results.key_row(
            results.RowKey.of("pid", "pid", cap), [0], [summarize(ep)], episodes=[ep],
            spread={s: summarize({k: v[i] for k, v in o.items()}) for s, o in zip(spread_seeds, others)},
            gains={"kp": float(g.kp), "ti": float(g.ti), "td": float(g.td)}))
        traces[cap] = jax.tree_util.tree_map(lambda x: np.asarray(x[i]), tr)
    return rows, traces


def run(cfg: SearchConfig, preset: str, env_cfg: EnvConfig, eval_cfg: EvalConfig,
        gains_path: Path = GAINS_PATH, table_path: Optional[Path] = None,
        fig_path: Optional[Path] = None, log=print) -> dict:
    """``make tune-pid``: search (``preset`` names ``cfg`` in the gains file), commit the
    winners as config, then their Table I rows on the evaluation set and the figure."""
    table_path = table_path or results.RESULTS_DIR / "table1.json"
    fig_path = fig_path or results.RESULTS_DIR / "pid_timeseries.png"
    t0 = time.time()
    log(f"PID search over v_max in {PID_CAPS} m/s ({preset} preset): rungs {stage_plan(cfg)}, "
        f"{episodes_per_cap(cfg):,} candidate-episodes per cap")
    found, curves, final = search(pid_env(env_cfg), cfg, eval_cfg, PID_CAPS, log)
    prov = results.provenance({"search": cfg, "final_box": final.box, "env": env_cfg,
                               "eval": eval_cfg}, time.time() - t0, seeds=list(PID_SEARCH_SEEDS))
    results.atomic_write_json(gains_path, {
        "gains": found, "objective": "SR% - FR% - 0.1*CONT_s on training initial states",
        "box": final.box, "bound_margin": BOUND_MARGIN, "convergence": curves,
        "rungs": stage_plan(cfg), "episodes_per_cap": episodes_per_cap(cfg),
        "preset": preset, "provenance": prov})
    curve = Path(gains_path).stem.replace("gains", "search_convergence")  # pid_hand_gains: its own
    plots.convergence(curves, Path(gains_path).with_name(f"{curve}.png"),
                      f"PID search ({preset} preset): best objective vs candidates evaluated")
    rows, traces = pid_rows(env_cfg, load_gains(gains_path), eval_cfg)
    prov = results.provenance({"search": cfg, "env": env_cfg, "eval": eval_cfg},
                              time.time() - t0, seeds=[0])
    results.write_table(table_path, "table1", rows, eval_cfg, env_cfg.task.p_g, prov)
    k = example_episode(traces[PID_CAPS[0]]["e"])
    plots.timeseries([(f"PID, |v_rz| <= {cap:g} m/s", jax.tree_util.tree_map(lambda x: x[k], traces[cap]))
                      for cap in sorted(traces)], env_cfg.task.dt, fig_path,
                     f"PID on evaluation episode {k} (p_b0 = {traces[PID_CAPS[0]]['e'][k, 0] + env_cfg.task.p_g:.3f} m)")
    log(results.format_table(rows))
    return {"rows": rows, "gains": found}

"""``make lqr``: the LQR design of Table III (design/lqr_design.py: identification, one gain per
error weight, the weight picked per cap on training initial states), its gains and model
committed to experiments/configs/lqr_gains.json, then every cap's gain on the shared
evaluation set (table3.json) and the figure."""

from __future__ import annotations

import time
from pathlib import Path
from typing import Optional

import jax
import jax.numpy as jnp
import numpy as np

from .. import results
from ..config import EnvConfig, EvalConfig
from ..constants import LQR_ID_SEED, LQR_TUNE_SEED, PID_CAPS, SPREAD_EVAL_SEEDS
from ..control import lqr
from ..design import pid_search
from ..design.envs import full_env
from ..design.lqr_design import GAINS_PATH, Q_E_SCALES, LQRPreset, design, load_gains
from ..evaluate import evaluate, example_episode, on_other_sets, summarize
from . import plots


def lqr_rows(env_cfg: EnvConfig, gains: dict[float, np.ndarray], eval_cfg: EvalConfig,
             spread_seeds=SPREAD_EVAL_SEEDS):
    """Every cap's gain on the evaluation set in one batched call: (rows, traces); each row
    with its intervals over the episodes and its values on the further evaluation sets."""
    caps = sorted(gains)
    env, ctrl = full_env(env_cfg), lqr.make_controller()
    Ks, v_max = jnp.asarray(np.stack([gains[c] for c in caps])), np.asarray(caps, np.float32)
    per_ep, tr = evaluate(env, ctrl, Ks, eval_cfg, keep_traces=True, batch_params=True, v_max=v_max)
    per_ep = jax.tree_util.tree_map(np.asarray, per_ep)
    others = on_other_sets(env, ctrl, Ks, eval_cfg, spread_seeds, True, v_max)
    one = lambda m, i: {k: v[i] for k, v in m.items()}
    rows = [results.key_row(results.RowKey.of("lqr", "full", c), [0],
                            [summarize(one(per_ep, i))], episodes=[one(per_ep, i)],
                            spread={s: summarize(one(o, i)) for s, o in zip(spread_seeds, others)},
                            K=[float(x) for x in gains[c]])
            for i, c in enumerate(caps)]
    return rows, jax.tree_util.tree_map(np.asarray, tr)


def run(preset_cfg: LQRPreset, preset: str, env_cfg: EnvConfig, eval_cfg: EvalConfig,
        gains_path: Path = GAINS_PATH, table_path: Optional[Path] = None,
        fig_path: Optional[Path] = None, log=print) -> dict:
    """``make lqr``: design (``preset`` names ``preset_cfg`` in the gains file), commit the
    gains as config, then their Table III rows on the evaluation set and the figure."""
    table_path = table_path or results.RESULTS_DIR / "table3.json"
    t0 = time.time()
    pid_gains = pid_search.load_gains()[PID_CAPS[0]]
    found, model, info = design(env_cfg, eval_cfg, preset_cfg, pid_gains, log)
    prov = results.provenance({"preset": preset_cfg, "env": env_cfg, "eval": eval_cfg,
                               "q_e_scales": Q_E_SCALES}, time.time() - t0,
                              seeds=[LQR_ID_SEED, LQR_TUNE_SEED])
    results.atomic_write_json(gains_path, {
        "gains": found, "model": {"A": model.A.tolist(), "B": model.B.tolist()},
        "identification": info, "preset": preset,
        "objective": "SR% - FR% - 0.1*CONT_s on training initial states", "provenance": prov})
    rows, tr = lqr_rows(env_cfg, load_gains(gains_path), eval_cfg)
    prov = dict(prov, wall_s=round(time.time() - t0, 2))
    results.write_table(table_path, "table3", rows, eval_cfg, env_cfg.task.p_g, prov)
    if fig_path is not None:
        k = example_episode(tr["e"][0])
        plots.timeseries([(r["name"], jax.tree_util.tree_map(lambda x: x[i, k], tr))
                          for i, r in enumerate(rows)], env_cfg.task.dt, fig_path,
                         f"LQR (full observation) on evaluation episode {k}")
    log(results.format_table(rows))
    return {"rows": rows, "gains": found}

"""The hypothesis ablation (Table II): conditions as data -> training runs -> one table.

The paper's claim: RL beats PID because it sees more (H3), not because it tunes better
(H1) or maps nonlinearly (H2). Its test: give the RL actor only PID's inputs [e, e', e'']
(critic keeps the full state), train with the e_goal curriculum 0.3 -> 0.15 -> 0.05 under
each velocity cap, and compare with PID (Table I) and with the full-observation RL row.

Which conditions test which hypothesis (``make ablation H=...``):
  H1  the linear actor on PID's inputs at PID's caps (0.1, 0.3, 0.5), an RL-tuned
      incremental PID: if gradient-based tuning were the advantage, it would beat the
      searched PID gains at the same cap.
  H2  the MLP and the linear actor on PID's inputs at every cap including none, trained
      identically: if the nonlinear map were the advantage, the MLP would beat the linear.
  H3  PID's inputs vs the full observation, trained identically (Table III's subsets,
      ``H=obs``): only the information differs. Table II's MLP row at the RL cap vs Table
      I's full-observation row is the paper's comparison, which also differs in curriculum.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path
from typing import Optional

from .. import results, rpo, training
from ..config import FULL_OBS_NAMES, OBS_MODES, ConfigError, EnvConfig, EvalConfig, shown
from ..constants import ABLATION_CAPS, PAPER_CURRICULUM, RL_V_MAX
from ..training import Variant
from .train import clear_run, export_policies, policy_file_name, train_and_evaluate

# Table II: the paper's MLP actor on PID's inputs, and beside it (same program, same
# training) the linear actor clip(w . [e, e', e''] + b): an RL-tuned incremental PID.
TABLE2_MLP = tuple(Variant("pid", cap, PAPER_CURRICULUM) for cap in ABLATION_CAPS)
TABLE2_LINEAR = tuple(Variant("pid", cap, PAPER_CURRICULUM, "linear") for cap in ABLATION_CAPS)
TABLE2 = TABLE2_MLP + TABLE2_LINEAR
# Beyond the paper (docs/beyond.md, table3.json): which signal carries the advantage? PID's inputs,
# then + v_rz, + theta and omega, + v_b, then the full 8 (adds a_prev), all at the Table I
# row's cap and training (no curriculum), one vmapped program (subsets as masks).
OBS_SUBSETS = tuple(Variant(o, RL_V_MAX, None)
                    for o in ("pid", "pid+vz", "pid+vz+beam", "pid+vz+beam+vb", "full"))
HYPOTHESES = {
    "H1": TABLE2_LINEAR[:3],  # the linear actor vs the searched PID at PID's caps
    "H2": TABLE2,  # the MLP vs the linear actor on the same inputs, every cap
    "H3": tuple(v for v in OBS_SUBSETS if v.obs in ("pid", "full")),  # Table III's pair
}


def conditions_for(h: Optional[str]) -> tuple[Variant, ...]:
    if h in (None, "", "all"):
        return TABLE2
    if h == "obs":
        return OBS_SUBSETS
    if h not in HYPOTHESES:
        raise ConfigError(f"unknown hypothesis {h!r}: choose H1, H2, H3, all or obs")
    return HYPOTHESES[h]


# Config entries that do not change what a run learns or how it is evaluated.
_NOT_TRAINING = {"mjcf_path", "iterations_per_call", "eval_episodes", "checkpoint_every"}


def _training_config(cfg):
    if isinstance(cfg, dict):
        return {k: _training_config(v) for k, v in cfg.items() if k not in _NOT_TRAINING}
    return cfg


def reference_row(cond: Variant, table_path: Path, env_cfg: EnvConfig,
                  train_cfg: rpo.TrainConfig, eval_cfg: EvalConfig) -> Optional[dict]:
    """The row for ``cond`` from another table (e.g. Table I's full-obs row) when it was
    trained and evaluated with exactly this configuration (same seeds, so the same keys):
    retraining it would repeat the same run. None when absent or different."""
    try:
        rows = json.loads(Path(table_path).read_text())["rows"]
    except (OSError, ValueError, KeyError, TypeError):
        return None
    want = _training_config(results.to_dict(
        {"env": training.env_config(env_cfg, [cond]),
         "train": dataclasses.replace(train_cfg, curriculum=cond.curriculum), "eval": eval_cfg}))
    for row in rows:
        got = (row.get("provenance") or {}).get("config") or {}
        if (row.get("name") == cond.name and row.get("seeds") == train_cfg.seeds
                and _training_config({k: got.get(k) for k in want}) == want):
            return row
    return None


def _annotate(row: dict, cond: Variant) -> dict:
    """What an ablation row says beyond the metrics: curriculum, critic, actor inputs."""
    return dict(row, curriculum=cond.curriculum, critic="privileged (full 8)",
                actor_inputs=[FULL_OBS_NAMES[i] for i in OBS_MODES[cond.obs]])


def run(conditions, env_cfg: EnvConfig, train_cfg: rpo.TrainConfig, eval_cfg: EvalConfig,
        table_path: Path, fig_path: Optional[Path], run_root: Path, log=print,
        table_name: str = "table2", bar_path: Optional[Path] = None,
        reuse_from: Optional[Path] = None, policy_dir: Optional[Path] = None) -> dict:
    """Train every condition's seeds (same-curriculum conditions side by side, vmapped),
    evaluate on the shared evaluation set, merge rows into ``table_path``, draw Fig. 4-style
    series. With ``reuse_from``, a condition whose identical run is already a row there is
    copied (marked with ``source``) instead of trained again. Every trained row's policy
    file goes to ``policy_dir`` (named by train.policy_file_name; its path in the row)."""
    t0 = time.time()
    rows, panels, reused = [], [], []
    if reuse_from is not None:
        reused = _reused(conditions, reuse_from, env_cfg, train_cfg, eval_cfg, log)
        names = {r["name"] for r in reused}
        conditions = [c for c in conditions if c.name not in names]
    for group in training.groups(conditions):
        log(f"== RL, {[(c.obs, c.v_max) for c in group]}, curriculum {group[0].curriculum}")
        sub = group[0].obs if len({c.obs for c in group}) == 1 else "subsets"
        run_dir = Path(run_root) / f"{sub}_obs"
        clear_run(run_dir)
        out = train_and_evaluate(env_cfg, train_cfg, group, eval_cfg,
                                 training.Loop(run_dir=run_dir), log=log)
        if policy_dir is not None:
            export_policies(out, [Path(policy_dir) / policy_file_name(table_name, v) for v in group])
        for cond, row, example in zip(group, out["rows"], out["examples"]):
            rows.append(_annotate(row, cond))
            panels.append((cond.name, example))
    prov = results.provenance({"conditions": list(conditions), "env": env_cfg,
                               "train": train_cfg, "eval": eval_cfg},
                              time.time() - t0, seeds=rows[0]["seeds"] if rows else [])
    rows = rows + reused  # reused rows keep the provenance of the run that produced them
    doc = results.write_table(table_path, table_name, rows, eval_cfg, env_cfg.task.p_g, prov)
    _figures(rows, panels, env_cfg, fig_path, bar_path)
    log(results.format_table(rows))
    return doc


def _reused(conditions, reuse_from: Path, env_cfg, train_cfg, eval_cfg, log) -> list[dict]:
    out = []
    for cond in conditions:
        ref = reference_row(cond, reuse_from, env_cfg, train_cfg, eval_cfg)
        if ref is not None:
            log(f"== {cond.name}: identical run found in {shown(reuse_from)}, reused")
            out.append(_annotate(dict(ref, source=f"{Path(reuse_from).name} (identical config)"),
                                 cond))
    return out


def _figures(rows, panels, env_cfg, fig_path, bar_path) -> None:
    if fig_path is not None and panels:
        from .plots import timeseries
        timeseries(panels, env_cfg.task.dt, fig_path,
                   "RL with PID-equivalent actor inputs (privileged critic, curriculum), seed 0")
    if bar_path is not None and rows:
        from .plots import obs_bars
        steps = rows[0].get("env_steps_per_seed")
        obs_bars(rows, bar_path, "RL actor observation subsets (privileged critic), "
                 f"v_max {rows[0]['v_max']}, {len(rows[0]['seeds'])} seeds"
                 + (f", {steps / 1e6:.1f}M env steps each" if steps else ""))

"""The hypothesis ablation (Table II): conditions as data -> training runs -> one table.

The paper's claim: RL beats PID because it sees more (H3), not because it tunes better
(H1) or maps nonlinearly (H2). Its test: give the RL actor only PID's inputs [e, e', e'']
(critic keeps the full state), train with the e_goal curriculum 0.3 -> 0.15 -> 0.05 under
each velocity cap, and compare with PID (Table I) and with the full-observation RL row.

Which conditions test which hypothesis (``make ablation H=...``):
  H1  RL on PID inputs at PID's caps (0.1, 0.3, 0.5): if gradient-based tuning were the
      advantage, these would beat the searched PID gains at the same cap.
  H2  RL on PID inputs at every cap including none: a nonlinear map of the same inputs;
      if nonlinearity were the advantage, some cap would approach the full-obs RL row.
  H3  RL on PID inputs vs RL on the full observation at the same cap (0.5): only the
      information differs.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Optional

from . import results, rpo, trainer
from .config import ConfigError, EnvConfig, EvalConfig

RL_FULL_V_MAX = 0.5  # the cap of the Table I full-observation RL row (cli.RL_DEFAULT_V_MAX)


@dataclasses.dataclass(frozen=True)
class Condition:
    """One row of an ablation: what the actor sees, the cap, the curriculum."""

    obs: str  # actor observation mode (critic: always the full 8)
    v_max: Optional[float]
    curriculum: Optional[tuple[tuple[float, float], ...]] = rpo.PAPER_CURRICULUM

    @property
    def name(self) -> str:
        return trainer.row_name(self.obs, self.v_max)


TABLE2 = (Condition("pid", 0.1), Condition("pid", 0.3), Condition("pid", 0.5),
          Condition("pid", None))
HYPOTHESES = {
    "H1": TABLE2[:3],
    "H2": TABLE2,
    "H3": (TABLE2[2],),  # compared with the Table I full-obs row at the same cap
}


def conditions_for(h: Optional[str]) -> tuple[Condition, ...]:
    if h in (None, "", "all"):
        return TABLE2
    if h not in HYPOTHESES:
        raise ConfigError(f"unknown hypothesis {h!r}: choose H1, H2, H3 or all")
    return HYPOTHESES[h]


def groups(conditions) -> dict:
    """Conditions that differ only in the cap train together: one vmapped program each."""
    out: dict = {}
    for c in conditions:
        out.setdefault((c.obs, c.curriculum), []).append(c)
    return out


def run(conditions, env_cfg: EnvConfig, train_cfg: rpo.TrainConfig, eval_cfg: EvalConfig,
        table_path: Path, fig_path: Optional[Path], run_root: Path, log=print) -> dict:
    """Train every condition's seeds (same-obs conditions side by side, vmapped), evaluate
    on the shared evaluation set, merge rows into ``table_path``, draw Fig. 4-style series."""
    t0 = time.time()
    rows, panels = [], []
    for (obs, curriculum), conds in groups(conditions).items():
        caps = [c.v_max for c in conds]
        log(f"== RL ({obs} obs), caps {caps}, curriculum {curriculum}")
        cfg = dataclasses.replace(env_cfg, task=dataclasses.replace(
            env_cfg.task, obs_mode=obs, init_outside_goal=curriculum is not None))
        tcfg = dataclasses.replace(train_cfg, curriculum=curriculum)
        out = trainer.run(cfg, tcfg, eval_cfg, run_root / f"{obs}_obs", fresh=True, caps=caps,
                          log=log)
        for cond, row, example in zip(conds, out["rows"], out["examples"][1]):
            rows.append(dict(row, name=cond.name, curriculum=curriculum,
                             critic="privileged (full 8)"))
            panels.append((cond.name, example))
    prov = results.provenance({"conditions": [dataclasses.asdict(c) for c in conditions],
                               "env": env_cfg, "train": train_cfg, "eval": eval_cfg},
                              time.time() - t0, seeds=rows[0]["seeds"] if rows else [])
    doc = results.write_table(table_path, "table2", rows, eval_cfg, env_cfg.task.p_g, prov)
    if fig_path is not None and panels:
        from .plots import timeseries
        timeseries(panels, env_cfg.task.dt, fig_path,
                   "RL with PID-equivalent actor inputs (privileged critic, curriculum), seed 0")
    log(results.format_table(rows))
    return doc

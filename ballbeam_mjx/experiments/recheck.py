"""``make eval``: every committed RL row re-evaluated from its policy file, compared with
the committed JSON. GPU training is not bit-reproducible, but its evaluation is a pure
function of the policy: any device gives the same numbers up to a rounding that can flip
an episode or two of 1000 (docs/protocol.md), which TOLERANCE allows and nothing more.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional, Sequence

from .. import results
from ..config import REPO_ROOT, ConfigError, EvalConfig
from ..evaluate import evaluate, summarize
from ..policy import load_policy

TABLES = ("table1.json", "table2.json", "table3.json")
# |re-evaluated - committed| per metric mean. FLIP_SHARE: the share of episodes a rounding
# may move (5 of 1000), so 0.5 SR/FR points; 0.05 s on CONT and CLIT (3 samples at 60 Hz);
# SE 0.1 mm or, where episodes end far from the goal, FLIP_SHARE of its value.
FLIP_SHARE = 5 / 1000
TOLERANCE = {"SR": 100 * FLIP_SHARE, "FR": 100 * FLIP_SHARE, "SE_mm": 0.1,
             "CONT_s": 0.05, "CLIT_s": 0.05}


def within(metric: str, got: float, committed: float) -> bool:
    """Whether a re-evaluated mean agrees with the committed one (TOLERANCE). SE's allowance
    grows with its size: a diverging row's SE is hundreds of mm per episode, so a rounding
    that moves a few of its episodes moves the mean by far more than 0.1 mm."""
    allowed = TOLERANCE[metric]
    if metric == "SE_mm":
        allowed = max(allowed, FLIP_SHARE * abs(committed))
    return abs(got - committed) <= allowed


def rows_with_policies(results_dir: Path, tables: Sequence[str] = TABLES) -> list[tuple[str, dict, dict]]:
    """(table file, its eval section, row) for every RL row that names a policy file."""
    out = []
    for name in tables:
        path = Path(results_dir) / name
        if not path.is_file():
            continue
        doc = json.loads(path.read_text())
        out += [(name, doc["eval"], r) for r in doc["rows"] if r.get("controller") == "rl"
                and r.get("policy")]
    return out


def reevaluate(row: dict, eval_cfg: EvalConfig) -> dict:
    """The row's metrics from its policy file: {metric: mean over seeds}."""
    path = Path(row["policy"])
    env, ctrl, params, seeds, _ = load_policy(path if path.is_absolute() else REPO_ROOT / path)
    if seeds != row["seeds"]:
        raise ConfigError(f"{row['policy']} holds seeds {seeds}, the row {row['name']!r} {row['seeds']}")
    per_ep, _ = evaluate(env, ctrl, params, eval_cfg, batch_params=True)
    per_seed = [summarize({k: v[i] for k, v in per_ep.items()}) for i in range(len(seeds))]
    return {k: results.stat([s[k] for s in per_seed])["mean"] for k in results.METRIC_KEYS}


def recheck(results_dir: Path, eval_cfg: Optional[EvalConfig] = None,
            tables: Sequence[str] = TABLES, names: Optional[Sequence[str]] = None,
            log=print) -> list[dict]:
    """Re-evaluate every RL row with a policy file (or those ``names``) on its table's
    protocol (or ``eval_cfg``: then shown, not compared). Returns one record per row."""
    records = []
    for table, ev, row in rows_with_policies(results_dir, tables):
        if names is not None and row["name"] not in names:
            continue
        cfg = eval_cfg or EvalConfig(episodes=ev["episodes"], duration_s=ev["duration_s"],
                                     seed=ev["seed"])
        got = reevaluate(row, cfg)
        diff = {k: got[k] - row[k]["mean"] for k in results.METRIC_KEYS}
        ok = None if eval_cfg else all(within(k, got[k], row[k]["mean"]) for k in diff)
        records.append({"table": table, "name": row["name"], "got": got, "diff": diff, "ok": ok})
        verdict = {None: "(other protocol, not compared)", True: "matches", False: "DIFFERS"}[ok]
        log(f"{table:<12} {row['name']:<34} SR {got['SR']:6.1f} (committed "
            f"{row['SR']['mean']:6.1f})  CONT {got['CONT_s']:.3f} ({row['CONT_s']['mean']:.3f})  {verdict}")
    return records


def protocol_of(s_eval: EvalConfig, default: EvalConfig = EvalConfig()) -> Optional[EvalConfig]:
    """None (each table's own protocol) unless the command line changed the evaluation."""
    return None if s_eval == default else s_eval

"""``make eval``: every committed row of Tables I-III re-evaluated and compared with the
committed JSON: an RL row from its policy file, a PID row from its gains, an LQR row from
its K, each on its own table's protocol. GPU training is not bit-reproducible, but an
evaluation is a pure function of the controller: any device gives the same numbers up to
a rounding that can flip an episode or two of 1000 (docs/protocol.md), which TOLERANCE
allows and nothing more. A row copied from another table (``source``) is checked against
that table's row instead: the same commit and the same per-seed values, or it is stale.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional, Sequence

import dataclasses

import jax.numpy as jnp

from .. import results
from ..cap import VelocityCap
from ..config import REPO_ROOT, ConfigError, EnvConfig, EvalConfig
from ..control import lqr, pid
from ..design.pid_search import CONTROLLER
from ..env import BallBeamEnv
from ..evaluate import evaluate, summarize
from ..policy import env_cfg_from_dict, load_policy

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


def checkable(row: dict) -> bool:
    """A row make eval can rebuild: an RL row with a policy file, a PID row with its gains,
    an LQR row with its K, or a copy of another table's row."""
    return "source" in row or bool(row.get("policy")) or (
        row.get("controller") == "pid" and "gains" in row) or (
        row.get("controller") == "lqr" and "K" in row)


def rows_to_check(results_dir: Path, tables: Sequence[str] = TABLES) -> list[tuple[str, dict, dict]]:
    """(table file, its eval section, row) for every row make eval can rebuild."""
    out = []
    for name in tables:
        path = Path(results_dir) / name
        if not path.is_file():
            continue
        doc = json.loads(path.read_text())
        out += [(name, doc["eval"], r) for r in doc["rows"] if checkable(r)]
    return out


def _row_env(row: dict, obs: str) -> BallBeamEnv:
    """The env a PID or LQR row was evaluated in: its provenance's env config (the default
    where it has none), with the observation its controller reads."""
    env_cfg = (row.get("provenance") or {}).get("config", {}).get("env")
    env_cfg = env_cfg_from_dict(env_cfg) if env_cfg else EnvConfig()
    return BallBeamEnv(dataclasses.replace(env_cfg, task=dataclasses.replace(
        env_cfg.task, obs=obs)))


def reevaluate(row: dict, eval_cfg: EvalConfig) -> dict:
    """The row's metrics rebuilt from its policy file, gains or K: {metric: mean over seeds}."""
    if row.get("policy"):
        path = Path(row["policy"])
        env, ctrl, params, seeds, _ = load_policy(path if path.is_absolute() else REPO_ROOT / path)
        if seeds != row["seeds"]:
            raise ConfigError(f"{row['policy']} holds seeds {seeds}, the row {row['name']!r} {row['seeds']}")
        per_ep, _ = evaluate(env, ctrl, params, eval_cfg, batch_params=True)
        per_seed = [summarize({k: v[i] for k, v in per_ep.items()}) for i in range(len(seeds))]
        return {k: results.stat([s[k] for s in per_seed])["mean"] for k in results.METRIC_KEYS}
    v_max = VelocityCap.parse(row["v_max"]).limit
    if row["controller"] == "pid":
        env = _row_env(row, "pid")
        g = row["gains"]
        ctrl, params = CONTROLLER(env.cfg.task.dt), pid.PIDGains.make(g["kp"], g["ti"], g["td"])
    else:
        env, ctrl, params = _row_env(row, "full"), lqr.make_controller(), jnp.asarray(row["K"], jnp.float32)
    per_ep, _ = evaluate(env, ctrl, params, eval_cfg, v_max=v_max)
    return summarize(per_ep)


def stale_copy(row: dict, results_dir: Path) -> Optional[str]:
    """Why a copied row (``source``: "table1.json (...)") no longer is its source row
    (missing, another commit, other per-seed values), or None when it still is."""
    table = str(row["source"]).split(" ")[0]
    try:
        rows = json.loads((Path(results_dir) / table).read_text())["rows"]
    except (OSError, ValueError, KeyError):
        return f"its source {table} is missing"
    key = results.row_key(row)
    src = next((r for r in rows if results.row_key(r) == key and "source" not in r), None)
    if src is None:
        return f"{table} has no row {key.label!r}"
    commit = lambda r: (r.get("provenance") or {}).get("git_commit")
    if commit(src) != commit(row):
        return f"made at {commit(row)}, {table}'s row at {commit(src)}"
    differ = [k for k in results.METRIC_KEYS if src[k]["per_seed"] != row[k]["per_seed"]]
    return f"its per-seed {', '.join(differ)} differ from {table}'s" if differ else None


def recheck(results_dir: Path, eval_cfg: Optional[EvalConfig] = None,
            tables: Sequence[str] = TABLES, names: Optional[Sequence[str]] = None,
            log=print) -> list[dict]:
    """Re-evaluate every row make eval can rebuild (or those ``names``) on its table's
    protocol (or ``eval_cfg``: then shown, not compared); a copied row is compared with
    its source row instead. Returns one record per row."""
    records = []
    for table, ev, row in rows_to_check(results_dir, tables):
        if names is not None and row["name"] not in names:
            continue
        if "source" in row:
            why = stale_copy(row, results_dir)
            records.append({"table": table, "name": row["name"], "ok": why is None, "stale": why})
            log(f"{table:<12} {row['name']:<34} copy of {row['source']}: "
                + ("matches its source" if why is None else f"STALE ({why})"))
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

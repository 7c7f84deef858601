"""``make eval``: every committed row of Tables I-III re-evaluated and compared with the
committed JSON: an RL row from its policy file, a PID row from its gains, an LQR row from
its K, each on its own table's protocol. GPU training is not bit-reproducible, but an
evaluation is a pure function of the controller: any device gives the same numbers up to
a rounding that flips a few episodes of 1000 that end near a threshold (docs/protocol.md),
which :func:`allowance` allows. A row outside it is measured for that sensitivity: it is
re-evaluated with its parameters moved by a few float32 roundings (PERTURBATIONS), and it
matches when the committed value lies within what those evaluations span (plus the
allowance): the controller gives the committed number under rounding alone. A row copied
from another table (``source``) is checked against that table's row instead: the same
commit and the same per-seed values, or it is stale.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Optional, Sequence

import dataclasses

import jax
import jax.numpy as jnp

from .. import registry, results
from ..cap import VelocityCap
from ..config import REPO_ROOT, ConfigError, EnvConfig, EvalConfig
from ..env import BallBeamEnv
from ..evaluate import evaluate, summarize
from ..policy import env_cfg_from_dict, load_policy

TABLES = ("table1.json", "table2.json", "table3.json")
# A flipped episode moves a metric's mean over N episodes by at most its range over N: 100
# points for the rates (SR, FR), the episode's duration for CONT and CLIT. FLIP_SHARE is the
# share of episodes a re-evaluation on another build may flip without more evidence: 1%.
FLIP_SHARE = 10 / 1000
# The rounding-level moves of a row's parameters (relative: float32's epsilon is 1.2e-7)
# with which a row outside the allowance is re-evaluated (:func:`sensitivity`).
PERTURBATIONS = (-2e-6, -1e-6, 1e-6, 2e-6)
# The most a row's rounding sensitivity may span (as flipped episodes, :func:`span_flips`)
# and still vouch for a committed value: 3% of the episodes. A row that rounding alone moves
# further is chaotic at this protocol: any nearby number would "match", so it does not.
MAX_SPAN_SHARE = 30 / 1000
SE_FLOOR_MM = 0.1  # SE's allowance near the goal, where its mean is a few mm
RATES = ("SR", "FR")
TIMES = ("CONT_s", "CLIT_s")


def allowance(metric: str, committed: float, duration_s: float) -> float:
    """How far a re-evaluated mean may be from the committed one: what FLIP_SHARE of the
    episodes can move it. SE has no range (a diverging episode's SE is hundreds of mm), so
    its allowance is FLIP_SHARE of its value, at least SE_FLOOR_MM."""
    if metric in RATES:
        return 100.0 * FLIP_SHARE
    if metric in TIMES:
        return FLIP_SHARE * duration_s
    return max(SE_FLOOR_MM, FLIP_SHARE * abs(committed))


def within(metric: str, got: float, committed: float, duration_s: float) -> bool:
    """Whether a re-evaluated mean agrees with the committed one (:func:`allowance`)."""
    return abs(got - committed) <= allowance(metric, committed, duration_s)


def flips(diff: dict, episodes: int, duration_s: float) -> float:
    """The fewest flipped episodes that explain the largest of the rates' and times'
    differences: the number make eval prints beside each row (FLIP_SHARE allows
    FLIP_SHARE x episodes)."""
    ranges = {**{k: 100.0 for k in RATES}, **{k: duration_s for k in TIMES}}
    return max(abs(diff[k]) * episodes / r for k, r in ranges.items())


def checkable(row: dict) -> bool:
    """A row make eval can rebuild: an RL row with a policy file, a row of a registered
    controller that carries its parameters (its entry's row_field: PID's gains, LQR's K),
    or a copy of another table's row."""
    entry = registry.get(row.get("controller") or "")
    return "source" in row or bool(row.get("policy")) or bool(
        entry and entry.row_params and entry.row_field in row)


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


def rebuild(row: dict, physics_edit=None):
    """(metrics function of the parameters, the row's parameters) from its policy file,
    gains or K; the function gives {metric: mean over the row's seeds} on an EvalConfig.
    ``physics_edit``: PhysicsConfig -> PhysicsConfig applied to the row's env (the
    solver-limit comparison, experiments/fidelity.py)."""
    edit = (lambda env: env.with_config(physics=physics_edit(env.cfg.physics))) \
        if physics_edit else (lambda env: env)
    if row.get("policy"):
        path = Path(row["policy"])
        env, ctrl, params, seeds, _ = load_policy(path if path.is_absolute() else REPO_ROOT / path)
        env = edit(env)
        if seeds != row["seeds"]:
            raise ConfigError(f"{row['policy']} holds seeds {seeds}, the row {row['name']!r} {row['seeds']}")

        def metrics(p, eval_cfg):
            per_ep, _ = evaluate(env, ctrl, p, eval_cfg, batch_params=True)
            per_seed = [summarize({k: v[i] for k, v in per_ep.items()}) for i in range(len(seeds))]
            return {k: results.stat([s[k] for s in per_seed])["mean"] for k in results.METRIC_KEYS}
        return metrics, params
    v_max = VelocityCap.parse(row["v_max"]).limit
    entry = registry.get(row["controller"])
    env = edit(_row_env(row, entry.obs))
    ctrl = entry.call("factory", env.cfg.task.dt)
    params = jax.tree_util.tree_map(jnp.asarray, entry.call("row_params", row))
    return (lambda p, eval_cfg: summarize(evaluate(env, ctrl, p, eval_cfg, v_max=v_max)[0])), params


def scaled(params, factor: float):
    """Every floating-point leaf of ``params`` times ``factor``."""
    return jax.tree_util.tree_map(
        lambda x: x * jnp.asarray(factor, x.dtype)
        if jnp.issubdtype(jnp.asarray(x).dtype, jnp.floating) else x, params)


def sensitivity(metrics, params, eval_cfg: EvalConfig, got: dict) -> dict:
    """{metric: [low, high]}: the range of a rebuilt row's metrics (:func:`rebuild`) over
    its re-evaluation ``got`` and one evaluation per PERTURBATIONS (its parameters x
    (1 + eps)). What rounding alone moves: a smooth controller stays put, a relay-like one
    (a PID near bang-bang) moves by tens of episodes."""
    runs = [got] + [metrics(scaled(params, 1.0 + eps), eval_cfg) for eps in PERTURBATIONS]
    return {k: [min(r[k] for r in runs), max(r[k] for r in runs)] for k in results.METRIC_KEYS}


def within_sensitivity(metric: str, committed: float, span: list, duration_s: float) -> bool:
    """The committed mean inside the measured span, widened by the allowance."""
    allowed = allowance(metric, committed, duration_s)
    return span[0] - allowed <= committed <= span[1] + allowed


def span_flips(span: dict, episodes: int, duration_s: float) -> float:
    """How many flipped episodes the widest of the rates' and times' sensitivity spans is
    worth: what :data:`MAX_SPAN_SHARE` bounds."""
    return flips({k: hi - lo for k, (lo, hi) in span.items()}, episodes, duration_s)


VOUCHED, CHAOTIC, OUTSIDE = "vouched", "chaotic", "outside"


def judge(row: dict, span: dict, episodes: int, duration_s: float) -> str:
    """What a row outside the allowance is, given its span under rounding-level moves:
    OUTSIDE (a committed mean outside the span: it differs), VOUCHED (inside a span no wider
    than MAX_SPAN_SHARE: it matches), or CHAOTIC (inside a wider span: rounding alone moves
    it further than the bound, so this check can neither confirm nor refute it)."""
    if not all(within_sensitivity(k, row[k]["mean"], span[k], duration_s)
               for k in results.METRIC_KEYS):
        return OUTSIDE
    return VOUCHED if span_flips(span, episodes, duration_s) <= MAX_SPAN_SHARE * episodes \
        else CHAOTIC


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


def compare(table: str, row: dict, cfg: EvalConfig, compared: bool) -> tuple[dict, str]:
    """One rebuilt row against its committed means: its record and make eval's verdict.
    Outside the allowance, the row's rounding sensitivity decides (:func:`sensitivity`)."""
    metrics, params = rebuild(row)  # built once: the perturbed evaluations reuse it
    got = metrics(params, cfg)
    diff = {k: got[k] - row[k]["mean"] for k in results.METRIC_KEYS}
    ok = all(within(k, got[k], row[k]["mean"], cfg.duration_s) for k in diff) if compared else None
    record = {"table": table, "name": row["name"], "got": got, "diff": diff,
              "flips": flips(diff, cfg.episodes, cfg.duration_s), "ok": ok}
    verdict = {None: "(other protocol, not compared)", True: "matches", False: "DIFFERS"}[ok]
    if ok is False:  # outside the allowance: is it what rounding alone does to this row?
        span = record["perturbed"] = sensitivity(metrics, params, cfg, got)
        record["span_flips"] = span_flips(span, cfg.episodes, cfg.duration_s)
        outcome = judge(row, span, cfg.episodes, cfg.duration_s)
        record["ok"] = {VOUCHED: True, OUTSIDE: False, CHAOTIC: None}[outcome]
        if outcome == CHAOTIC:
            record["chaotic"] = True
        verdict = ({VOUCHED: "matches within its rounding sensitivity", OUTSIDE: "DIFFERS",
                    CHAOTIC: "UNCHECKABLE: rounding alone moves it further than the bound; "
                             "the committed value lies inside that span"}[outcome]
                   + f" (under rounding-level parameter moves: SR {span['SR'][0]:.1f}-"
                   f"{span['SR'][1]:.1f}, CONT {span['CONT_s'][0]:.3f}-{span['CONT_s'][1]:.3f}, "
                   f"~{record['span_flips']:.1f} flips wide of at most "
                   f"{MAX_SPAN_SHARE * cfg.episodes:.0f})")
    return record, verdict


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
        record, verdict = compare(table, row, cfg, compared=eval_cfg is None)
        records.append(record)
        got = record["got"]
        log(f"{table:<12} {row['name']:<34} SR {got['SR']:6.1f} (committed "
            f"{row['SR']['mean']:6.1f})  CONT {got['CONT_s']:.3f} ({row['CONT_s']['mean']:.3f})"
            f"  ~{record['flips']:.1f} flips  {verdict}")
    return records


SENSITIVITY_FILE = "rounding_sensitivity.json"  # make eval's records, beside the tables


def write_records(records: list[dict], results_dir: Path, wall_s: float) -> Path:
    """make eval's records (each row's re-evaluation, its flips and, for a row outside the
    allowance, its span under rounding-level parameter moves) to SENSITIVITY_FILE beside
    the tables, atomically, with provenance: what the report shows beside each row."""
    path = Path(results_dir) / SENSITIVITY_FILE
    rules = {"perturbations": list(PERTURBATIONS), "flip_share": FLIP_SHARE,
             "max_span_share": MAX_SPAN_SHARE}
    results.atomic_write_json(path, {**rules, "records": records,
                                     "provenance": results.provenance(rules, wall_s)})
    return path


def protocol_of(s_eval: EvalConfig, default: EvalConfig = EvalConfig()) -> Optional[EvalConfig]:
    """None (each table's own protocol) unless the command line changed the evaluation."""
    return None if s_eval == default else s_eval

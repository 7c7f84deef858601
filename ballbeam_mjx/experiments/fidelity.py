"""``make solver-fidelity``: which constraint-solver limits keep the physics, before speed.

The profile (bench --profile) shows solver limits 1/1, and 1/1 with the low-level loop
unrolled, stepping about twice as fast as 4/4, and MJX's Cholesky as straight-line code
(1/1us, physics_setting.py) faster again. Speed counts only if the physics stays what the
tables measured. Per setting this job measures both sides of that:

- **the committed controllers**: every Table I row that make eval can rebuild (the searched
  PID per cap, RPO's policy over its seeds, the stock Brax PPO row) re-evaluated on Table
  I's protocol with the setting, each metric's mean against the committed row's 95%
  interval (results.interval: over seeds, or over episodes widened to further evaluation
  sets for a one-run row), with make eval's allowance for rounding-level flips;
- **the engines**: sim2sim's rows (MJX with the setting against MuJoCo's C engine, every
  group's physics edited) within sim2sim's targets, or missing them only as far as the C
  engine moves itself from starts shifted by 1 um (sim2sim.explained: the closed loop's
  sensitivity to rounding, as the PID at v_max 0.3 does at every setting).

The chosen setting is the fastest (in SETTINGS' order, fastest first) that keeps every row
of both; the document says which and why. -> solver_fidelity.json, written after every
setting and merged by setting (each with its own provenance), so a call cut off by a time
limit keeps the settings it finished and a later call adds the rest.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path
from typing import Optional

from .. import results
from ..config import ConfigError, EnvConfig, EvalConfig, shown
from . import recheck, sim2sim
from .physics_setting import Setting, parse

# fastest first (PERF.md's profile)
SETTINGS = tuple(Setting(*s) for s in ((1, 1, True, True), (1, 1, True), (1, 1, False),
                                       (4, 4, False)))
CHECKED = ("SR", "CONT_s", "SE_mm")


def row_check(row: dict, got: dict, duration_s: float) -> dict:
    """A re-evaluated row against its committed interval per metric (make eval's rounding
    allowance added on both sides: a flip of 1% of the episodes is not a physics change)."""
    out = {}
    for k in CHECKED:
        lo, hi = results.interval(row, k)
        slack = recheck.allowance(k, row[k]["mean"], duration_s)
        out[k] = {"got": got[k], "committed": row[k]["mean"], "interval": [lo, hi],
                  "within": lo - slack <= got[k] <= hi + slack}
    return out


def controllers(table: dict, limits, log) -> list[dict]:
    """Every rebuildable row of a table re-evaluated with the setting (its own protocol)."""
    ev = table["eval"]
    cfg = EvalConfig(episodes=ev["episodes"], duration_s=ev["duration_s"], seed=ev["seed"])
    out = []
    for row in table["rows"]:
        if not recheck.checkable(row) or "source" in row:
            continue
        metrics, params = recheck.rebuild(row, limits.edit)
        check = row_check(row, metrics(params, cfg), cfg.duration_s)
        out.append({"name": results.label(row), "metrics": check,
                    "within": all(c["within"] for c in check.values())})
        log(f"  {limits.name:>6}  {out[-1]['name']:<34} SR {check['SR']['got']:6.1f} "
            f"(committed {check['SR']['committed']:.1f}, interval {check['SR']['interval'][0]:.1f}-"
            f"{check['SR']['interval'][1]:.1f})  CONT {check['CONT_s']['got']:.3f} "
            f"({check['CONT_s']['committed']:.3f})  {'ok' if out[-1]['within'] else 'OUTSIDE'}")
    return out


def engines(env_cfg: EnvConfig, eval_cfg: EvalConfig, limits, out_dir: Path, log) -> dict:
    """sim2sim's comparison with every group's physics at the setting."""
    env_cfg = dataclasses.replace(env_cfg, physics=limits.edit(env_cfg.physics))
    doc = sim2sim.run(env_cfg, eval_cfg, Path(out_dir) / f"sim2sim_{limits.name.replace('/', 'x')}.json",
                      sim2sim.POLICY_PATH, sim2sim.PID_GAINS_PATH, sim2sim.LQR_GAINS_PATH,
                      log=log, same_physics=True)
    rows = [{"name": r["name"], "met": r["met"]["all"], "explained": sim2sim.explained(r),
             "diff_c_minus_mjx": r["diff_c_minus_mjx"]} for r in doc["rows"]]
    return {"all_met": doc["all_met"], "all_hold": all(r["met"] or r["explained"] for r in rows),
            "rows": rows}


def holds(setting: dict) -> bool:
    """Every controller row within its interval, every engine row met or explained."""
    return all(r["within"] for r in setting["controllers"]) and setting["engines"]["all_hold"]


def ranked(keys) -> list[str]:
    """Setting names fastest first (SETTINGS' order; names it does not hold last)."""
    order = [s.name for s in SETTINGS]
    return sorted(keys, key=lambda k: order.index(k) if k in order else len(order))


def choose(per_setting: dict) -> Optional[str]:
    """The fastest measured setting that holds."""
    return next((k for k in ranked(per_setting) if holds(per_setting[k])), None)


def write_setting(path: Path, key: str, body: dict) -> dict:
    """Merge one setting's measurements into solver_fidelity.json and choose again."""
    try:
        doc = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError):
        doc = {}
    per = dict(doc.get("settings", {}), **{key: body})
    doc = {"table": "solver_fidelity", "settings": per, "chosen": choose(per),
           "measured": ranked(per),
           "order": "fastest first, as measured by bench --profile (PERF.md)"}
    results.atomic_write_json(path, doc)
    return doc


def run(env_cfg: EnvConfig, sim_eval: EvalConfig, out_dir: Path, settings=SETTINGS,
        results_dir: Path = results.RESULTS_DIR, log=print) -> dict:
    table1 = json.loads((Path(results_dir) / "table1.json").read_text())
    path = Path(out_dir) / "solver_fidelity.json"
    doc = {}
    for limits in settings:
        t0 = time.time()
        log(f"== solver limits {limits.name}")
        body = {"controllers": controllers(table1, limits, log),
                "engines": engines(env_cfg, sim_eval, limits, out_dir, log)}
        body["holds"] = holds(body)
        body["provenance"] = results.provenance(
            {"env": env_cfg, "sim2sim_eval": sim_eval, "solver_limits": limits.as_list()},
            time.time() - t0)
        doc = write_setting(path, limits.name, body)
    log(f"chosen: {doc.get('chosen') or 'none of them'} (the fastest measured setting that keeps "
        "every Table I row within its interval and every sim2sim row within its targets or "
        f"its own rounding sensitivity; measured: {', '.join(doc.get('measured', []))}); wrote {shown(path)}")
    return doc


def add_parser(sub, common) -> None:
    p = sub.add_parser("solver-fidelity", help="Table I's rows and sim2sim at each solver-limit "
                                               "setting -> solver_fidelity.json")
    common(p)
    p.add_argument("--out-dir", default=str(results.RESULTS_DIR),
                   help="where solver_fidelity.json and the sim2sim files go")
    p.add_argument("--solver-limits", default=",".join(s.name for s in SETTINGS),
                   help="settings to compare, fastest first (default %(default)s)")
    p.set_defaults(func=cmd_fidelity)


def cmd_fidelity(args, settings) -> None:
    limits = parse(args.solver_limits)
    ev = settings.eval
    if args.episodes is None:
        ev = dataclasses.replace(ev, episodes=sim2sim.DEFAULT_EPISODES)
    if not (Path(results.RESULTS_DIR) / "table1.json").is_file():
        raise ConfigError("no experiments/results/table1.json: run make paper-gpu first")
    run(settings.env, ev, Path(args.out_dir), limits)


def _dsr(engine_row: dict) -> float:
    d = engine_row["diff_c_minus_mjx"]["SR"]
    return d["mean"] if isinstance(d, dict) else d


def table_md(doc: dict) -> str:
    """solver_fidelity.json as PERF.md's table: per setting, each Table I row's SR and CONT
    re-evaluated (committed in brackets where they differ) and each sim2sim row's C-minus-MJX
    SR difference, '*' marking an engine miss the C engine's own sensitivity explains."""
    settings = [doc["settings"][k] for k in doc["measured"]]
    names = [r["name"] for r in settings[0]["controllers"]]
    engine_names = [r["name"] for r in settings[0]["engines"]["rows"]]
    lines = ["| solver limits | " + " | ".join(f"{n}: SR / CONT" for n in names)
             + " | sim2sim dSR (C - MJX) per row | holds |",
             "|---|" + "---|" * (len(names) + 2)]
    for key, s in zip(doc["measured"], settings):
        cells = []
        for r in s["controllers"]:
            sr, cont = r["metrics"]["SR"], r["metrics"]["CONT_s"]
            cells.append(f"{sr['got']:.1f} / {cont['got']:.3f}"
                         + ("" if r["within"] else " (outside)"))
        eng = ", ".join(f"{_dsr(e):+.1f}" + ("" if e["met"] else "*" if e["explained"] else " (miss)")
                        for e in s["engines"]["rows"])
        lines.append(f"| {key} | " + " | ".join(cells) + f" | {eng} | {'yes' if s['holds'] else 'no'} |")
    lines.append("")
    lines.append("sim2sim rows, in order: " + ", ".join(engine_names) + f". Chosen: {doc['chosen']}.")
    return "\n".join(lines)

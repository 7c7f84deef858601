"""``make sweep`` / ``make sweep-gpu``: the training presets' knobs chosen by measurement.

A preset's epochs, minibatches, batch, budget and learning-rate schedule trade two things: how
many env steps a run needs to reach Table I's quality, and what a training call costs per env
step (the update's share of the call). Guessing one from the other is how a preset ends up
with an update that dominates (16 epochs on 2 CPU cores, about 60% of a call) or a budget
nobody measured. For each candidate of ``presets.SWEEP[preset]`` this job measures, as
separate parts:

- ``quality``: the candidate's whole training (Table I's variant, the candidate's seeds in
  one vmapped program, its learning-rate schedule, no early stop), then the final row on
  the evaluation set (SR / SE / CONT with their intervals over the seeds), and the env steps
  at which every seed's monitor first said SR 100%. Env steps and the row are the
  algorithm's: the same on any device up to float rounding, so the CPU preset's quality
  may be measured on a GPU (the row records where it ran).
- ``speed``: on this machine, the env's raw throughput at the candidate's batch (no
  learning), the training throughput and the update's share of a call (the same call with
  one gradient step: ``bench.train_call_shares``). Speed is the machine's: measured where
  the preset runs.

Everything goes to experiments/results/preset_sweep.json, under
``presets[preset][candidate][part]`` (speed per device), written after each candidate;
a part already recorded at this commit with this config is skipped, so a cut-off run
continues where it stopped.
"""

from __future__ import annotations

import dataclasses
import json
import time
from pathlib import Path
from typing import Optional, Sequence

import numpy as np

from .. import results, rpo, runlock, training
from ..config import ConfigError, EnvConfig, EvalConfig, shown, to_dict
from ..env import BallBeamEnv
from . import bench
from .train import clear_run, train_and_evaluate

SWEEP_PATH = results.RESULTS_DIR / "preset_sweep.json"
PARTS = ("quality", "speed")
SOLVED = 100.0  # the monitoring SR (%) every seed must reach to count as solved
SPEED_ITERATIONS = 5  # iterations per timed call of the speed part: a few seconds on 2 cores


def first_solved_steps(history: dict, solved: float = SOLVED) -> Optional[float]:
    """Env steps per seed at the first monitoring evaluation where every seed's SR >= solved
    (None: never)."""
    for steps, sr in zip(history["env_steps"], history["eval_sr"]):
        if min(sr) >= solved:
            return float(steps)
    return None


def _summary(row: dict) -> dict:
    """A row's mean and interval per metric, plus the per-seed values."""
    out = {}
    for k in ("SR", "SE_mm", "CONT_s", "FR"):
        if k in row:
            lo, hi = results.interval(row, k)
            out[k] = {"mean": row[k]["mean"], "interval": [lo, hi],
                      "per_seed": row[k].get("per_seed")}
    return out


def quality(env_cfg: EnvConfig, cfg: rpo.TrainConfig, eval_cfg: EvalConfig, name: str,
            log=print) -> dict:
    """The candidate's whole training and its final row (see the module docstring)."""
    run_dir = results.RUNS_DIR / f"sweep_{name}"
    t0 = time.time()
    with runlock.hold(run_dir):
        clear_run(run_dir)
        out = train_and_evaluate(env_cfg, cfg, [training.Variant("full")], eval_cfg,
                                 training.Loop(run_dir=run_dir), log=log)
    hist, row = out.history, out.rows[0]
    return {"final": _summary(row), "solved_at_env_steps": first_solved_steps(hist),
            "env_steps_per_seed": float(hist["env_steps"][-1]), "seeds": cfg.seeds,
            "monitor_sr": [list(map(float, sr)) for sr in hist["eval_sr"]],
            "monitor_env_steps": [float(s) for s in hist["env_steps"]],
            "compile_s": out.compile_s, "training_s": float(sum(hist["train_call_s"][1:])),
            "wall_s": round(time.time() - t0, 2), "device": results.device_name()}


def speed(env_cfg: EnvConfig, cfg: rpo.TrainConfig, log=print) -> dict:
    """Raw env throughput at the candidate's batch, training throughput, the call's shares."""
    timed = dataclasses.replace(cfg, num_seeds=1, iterations_per_call=SPEED_ITERATIONS)
    load_start = bench.load_average()
    rl_env = BallBeamEnv(training.rl_env_config(env_cfg))
    raw = bench.env_throughput(BallBeamEnv(env_cfg), (cfg.num_envs,), log=log)[0]
    rate, compile_s, shares = bench.train_call_shares(rl_env, timed, log)
    return {"raw_env_steps_per_s": raw["steps_per_s"], "train_env_steps_per_s": rate,
            "train_over_raw": rate / raw["steps_per_s"], "compile_s": compile_s,
            "shares": shares, "machine": bench.machine(), "device": results.device_name(),
            "load_avg_1min": [load_start, bench.load_average()]}  # at start and end: shared cores


def _load(path: Path) -> dict:
    return json.loads(Path(path).read_text()) if Path(path).is_file() else {}


def _done(doc: dict, preset: str, name: str, part: str, config: dict) -> bool:
    """Whether this part is recorded at this commit with this config (speed: on this device)."""
    entry = doc.get("presets", {}).get(preset, {}).get(name, {}).get(part)
    if part == "speed":
        entry = (entry or {}).get(results.device_slug())
    prov = (entry or {}).get("provenance", {})
    return bool(entry) and prov.get("git_commit") == results.git_commit() and prov.get(
        "config") == config


def _record(path: Path, preset: str, name: str, part: str, value: dict) -> dict:
    """Merge one measured part into the sweep file (atomic)."""
    doc = _load(path) or {"table": "preset_sweep"}
    cand = doc.setdefault("presets", {}).setdefault(preset, {}).setdefault(name, {})
    if part == "speed":
        cand.setdefault("speed", {})[results.device_slug()] = value
    else:
        cand[part] = value
    results.atomic_write_json(path, doc)
    return doc


def run(candidates: dict, preset: str, env_cfg: EnvConfig, eval_cfg: EvalConfig,
        parts: Sequence[str] = PARTS, only: Optional[Sequence[str]] = None,
        path: Path = SWEEP_PATH, log=print) -> dict:
    """Measure ``parts`` of every candidate (``only``: these names) into ``path``."""
    bad = sorted(set(only or ()) - set(candidates))
    if bad:
        raise ConfigError(f"unknown sweep candidate(s) {bad}: choose from {sorted(candidates)}")
    doc = _load(path)
    for name, cfg in candidates.items():
        if only and name not in only:
            continue
        for part in parts:
            config = json.loads(json.dumps(to_dict(  # as the file holds it (lists, not tuples)
                {"env": env_cfg, "train": cfg, "eval": eval_cfg, "part": part})))
            if _done(doc, preset, name, part, config):
                log(f"{preset}/{name} {part}: recorded at this commit, skipped")
                continue
            log(f"{preset}/{name} {part}")
            t0 = time.time()
            value = (quality(env_cfg, cfg, eval_cfg, f"{preset}_{name}", log) if part == "quality"
                     else speed(env_cfg, cfg, log))
            value["provenance"] = results.provenance(config, time.time() - t0, seeds=cfg.seeds)
            doc = _record(path, preset, name, part, value)
    log(table_md(doc, preset))
    log(f"wrote {shown(path)}")
    return doc


def _fmt(v, spec: str) -> str:
    return "-" if v is None else format(v, spec)


def table_md(doc: dict, preset: str) -> str:
    """The preset's candidates as a Markdown table (PERF.md's sweep sections)."""
    lines = ["| candidate | epochs x minibatches | envs | env steps | SR % | SE mm | CONT s "
             "| solved at (env steps) | train / raw | update share | quality on | speed on |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for name, cand in doc.get("presets", {}).get(preset, {}).items():
        q, cfg = cand.get("quality", {}), None
        for part in (cand.get("quality"), *(cand.get("speed") or {}).values()):
            if part:
                cfg = part["provenance"]["config"]["train"]
                break
        if cfg is None:
            continue
        f = q.get("final", {})
        mean = lambda k, spec: _fmt(f.get(k, {}).get("mean"), spec)
        speeds = cand.get("speed") or {}
        sp = speeds[sorted(speeds)[0]] if speeds else {}
        lines.append(
            f"| {name} | {cfg['num_epochs']} x {cfg['num_minibatches']} | {cfg['num_envs']} | "
            f"{q.get('env_steps_per_seed', cfg['total_env_steps']) / 1e6:.2f}M | {mean('SR', '.1f')} | {mean('SE_mm', '.2f')} | "
            f"{mean('CONT_s', '.2f')} | {_fmt(q.get('solved_at_env_steps'), ',.0f')} | "
            f"{_fmt(sp.get('train_over_raw'), '.0%')} | "
            f"{_fmt((sp.get('shares') or {}).get('update'), '.0%')} | {bench.card(q.get('device'))} | "
            f"{bench.card(sp.get('device'))} |")
    return "\n".join(lines)


def solved_quality(q: dict, se_mm: float, cont_s: float) -> bool:
    """Whether a quality part meets a preset's bar: SR 100 on every seed's final row, mean
    SE and CONT at most the bars (make train's: SE <= 2 mm, CONT <= 1.5 s)."""
    f = q.get("final", {})
    per_seed = f.get("SR", {}).get("per_seed") or [f.get("SR", {}).get("mean", 0.0)]
    return (bool(f) and float(np.min(per_seed)) >= SOLVED and f["SE_mm"]["mean"] <= se_mm
            and f["CONT_s"]["mean"] <= cont_s)


def add_parser(sub, common) -> None:
    p = sub.add_parser("sweep", help="the training preset's candidate knobs: quality (steps to "
                                     "solve, final row) and speed (update share) -> preset_sweep.json")
    common(p)
    p.add_argument("--preset", default="auto", help="whose candidates: cpu, gpu, smoke or auto")
    p.add_argument("--part", choices=PARTS + ("both",), default="both",
                   help="quality (the whole training and final row), speed (this machine's "
                        "throughput and update share) or both")
    p.add_argument("--only", default=None, help="comma-separated candidate names")
    p.add_argument("--out", default=str(SWEEP_PATH), help="the sweep file (default %(default)s)")
    p.set_defaults(func=cmd_sweep)


def cmd_sweep(args, settings) -> None:
    from . import presets  # lazy: the presets import the design modules
    preset = presets.pick(args.preset, presets.SWEEP)
    parts = PARTS if args.part == "both" else (args.part,)
    only = [n.strip() for n in args.only.split(",")] if args.only else None
    run(presets.SWEEP[preset], preset, settings.env, settings.eval, parts, only, Path(args.out))

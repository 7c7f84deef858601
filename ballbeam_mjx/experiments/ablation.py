"""The hypothesis ablation (Table II): conditions as data -> training runs -> one table.

The paper's claim: RL beats PID because it sees more (H3), not because it tunes better
(H1) or maps nonlinearly (H2). Its test: give the RL actor only PID's inputs [e, e', e'']
(critic keeps the full state), train with the e_goal curriculum 0.3 -> 0.15 -> 0.05 under
each velocity cap, and compare with PID (Table I) and with the full-observation RL row.

Which conditions test which hypothesis (``make ablation H=...``):
  H1  RL-PID: an actor that IS the incremental PID law, its three gains log parameters,
      trained by RPO at PID's caps (0.1, 0.3, 0.5) from three starts: the PID search box's
      geometric centre (a neutral start), the hand-tuned gains (the winners of the coarse
      grid a person would try, pid_search.HAND_GRID: the paper's RL against manual tuning)
      and the searched gains. If RL tuned better than the search, it would beat the searched
      PID at the same cap. Its law saturates through tanh, not a clip (rpo.pid_mean: the
      gains keep a gradient where the PID saturates), so at a start it is the searched law
      up to that softer knee; each row records its start, end gains, law and share of
      saturated steps.
  H2  the MLP on PID's inputs at every cap including none vs the best linear controller
      found by any method there (the searched PID, the RL-PID rows, the zero-initialised
      linear actor clip(w . [e, e', e''] + b) trained in the same program): if the
      nonlinear map were the advantage, the MLP would beat the best of them.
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

from .. import observation, results, rpo, runlock, training
from ..config import ConfigError, EnvConfig, EvalConfig, shown
from ..constants import ABLATION_CAPS, PAPER_CURRICULUM, PID_CAPS
from ..design import pid_search
from ..training import Variant
from ..design import cmaes_tune
from . import decomposition, hypotheses, plots, report
from .train import clear_run, export_policies, policy_file_name, train_and_evaluate

# Table II: the paper's MLP actor on PID's inputs, and beside it (same program, same
# training) the linear actor clip(w . [e, e', e''] + b) from zero weights, and RL-PID (the
# PID law, log gains) from the search box's centre and, at PID's caps, from the hand-tuned
# and the searched gains.
LINEAR_TAG = "zero-initialised"
CENTRE_TAG = "from the box centre"
SEARCHED_TAG = "from the searched gains"
HAND_TAG = "from the hand-tuned gains"
TABLE2_MLP = tuple(Variant("pid", cap, PAPER_CURRICULUM) for cap in ABLATION_CAPS)
TABLE2_LINEAR = tuple(Variant("pid", cap, PAPER_CURRICULUM, "linear", tag=LINEAR_TAG)
                      for cap in ABLATION_CAPS)
TABLE2_CENTRE = tuple(Variant("pid", cap, PAPER_CURRICULUM, "pid", tag=CENTRE_TAG,
                              pid_start=pid_search.box_centre()) for cap in ABLATION_CAPS)
# The gap decomposition's last step: the MLP on the full observation at each cap, in the
# same program as the rows above (same curriculum, budget and seeds), so against the MLP on
# PID's inputs only the information differs.
TABLE2_FULL = tuple(Variant("full", cap, PAPER_CURRICULUM) for cap in ABLATION_CAPS)


def _started_at(gains: dict, tag: str) -> tuple[Variant, ...]:
    return tuple(Variant("pid", cap, PAPER_CURRICULUM, "pid", tag=tag,
                         pid_start=tuple(float(getattr(gains[cap], k)) for k in ("kp", "ti", "td")))
                 for cap in PID_CAPS if cap in gains)


def from_searched(gains: Optional[dict] = None) -> tuple[Variant, ...]:
    """RL-PID started at the searched gains of each of PID's caps (``gains``: {cap: PIDGains},
    default the committed experiments/configs/pid_gains.json)."""
    return _started_at(pid_search.load_gains() if gains is None else gains, SEARCHED_TAG)


def from_hand(gains: Optional[dict] = None) -> tuple[Variant, ...]:
    """RL-PID started at the hand-tuned gains of each of PID's caps (``gains``, default the
    committed experiments/configs/pid_hand_gains.json, ``make tune-pid ARGS='--preset
    hand'``; none while that file is absent)."""
    if gains is None and not pid_search.HAND_GAINS_PATH.is_file():
        return ()
    gains = pid_search.load_gains(pid_search.HAND_GAINS_PATH) if gains is None else gains
    return _started_at(gains, HAND_TAG)


def table2(gains: Optional[dict] = None, hand: Optional[dict] = None) -> tuple[Variant, ...]:
    """Every Table II condition (one program: one curriculum)."""
    return (TABLE2_MLP + TABLE2_LINEAR + TABLE2_CENTRE + from_hand(hand) + from_searched(gains)
            + TABLE2_FULL)


# Beyond the paper (docs/beyond.md, table3.json): which signal carries the advantage? PID's inputs,
# then + v_rz, + theta and omega, + v_b, then the whole vector (adds a_prev), all at the Table I
# row's cap and training (no curriculum), one vmapped program (subsets as masks).
OBS_SUBSETS = tuple(Variant(o) for o in observation.ABLATION_ORDER)  # the RL row's cap
HYPOTHESES = ("H1", "H2", "H3")


def conditions_for(h: Optional[str], gains: Optional[dict] = None,
                   caps: Optional[tuple] = None) -> tuple[Variant, ...]:
    """The conditions ``make ablation H=h`` trains: H1 RL-PID from its starts at PID's
    caps (Table II's no-cap RL-PID row comes with all); H2 the MLP and the
    zero-initialised linear actor at every cap; H3 Table III's `pid` and `full` subsets;
    all (Table II) or obs (Table III's subsets). ``caps``: only the conditions at these
    velocity caps (a preset's smaller run: presets.ablation_plan)."""
    conds = _conditions_for(h, gains)
    return conds if caps is None else tuple(c for c in conds if c.v_max in caps)


def _conditions_for(h: Optional[str], gains: Optional[dict]) -> tuple[Variant, ...]:
    if h in (None, "", "all"):
        return table2(gains)
    if h == "obs":
        return OBS_SUBSETS
    if h == "H1":
        return (tuple(v for v in TABLE2_CENTRE if v.v_max in PID_CAPS) + from_hand()
                + from_searched(gains))
    if h == "H2":
        return TABLE2_MLP + TABLE2_LINEAR
    if h == "H3":
        return tuple(v for v in OBS_SUBSETS if v.obs in ("pid", "full"))
    raise ConfigError(f"unknown hypothesis {h!r}: choose H1, H2, H3, all or obs")


CRITIC = f"privileged (full {observation.SIZE})"  # what the rows say the critic reads
# Config entries that do not change what a run learns or how it is evaluated.
_NOT_TRAINING = {"mjcf_path", "iterations_per_call", "eval_episodes", "checkpoint_every"}


def _training_config(cfg):
    if isinstance(cfg, dict):
        return {k: _training_config(v) for k, v in cfg.items() if k not in _NOT_TRAINING}
    return cfg


def reference_row(cond: Variant, table_path: Path, env_cfg: EnvConfig,
                  train_cfg: rpo.TrainConfig, eval_cfg: EvalConfig) -> Optional[dict]:
    """The row for ``cond`` from another table (e.g. Table I's full-obs row) when it was
    trained and evaluated with exactly this configuration (same seeds, so the same keys)
    by this very code (its commit is this run's, and clean): retraining it would repeat
    the same run. None when absent or different. A copy stays checked against its source
    after that: make eval flags one whose source row has changed (recheck.stale_copy)."""
    try:
        rows = json.loads(Path(table_path).read_text())["rows"]
    except (OSError, ValueError, KeyError, TypeError):
        return None
    want = _training_config(results.to_dict(
        {"env": training.env_config(env_cfg, [cond]),
         "train": dataclasses.replace(train_cfg, curriculum=cond.curriculum), "eval": eval_cfg}))
    commit = results.git_commit()
    for row in rows:
        prov = row.get("provenance") or {}
        got = prov.get("config") or {}
        if (results.row_key(row) == cond.key and row.get("seeds") == train_cfg.seeds
                and prov.get("git_commit") == commit and not commit.endswith("+dirty")
                and commit != "unknown"
                and _training_config({k: got.get(k) for k in want}) == want):
            return row
    return None


def _annotate(row: dict, cond: Variant) -> dict:
    """What an ablation row says beyond the metrics: curriculum, critic, actor inputs."""
    return dict(row, curriculum=cond.curriculum, critic=CRITIC,
                actor_inputs=list(observation.subset(cond.obs).fields))


def run(conditions, env_cfg: EnvConfig, train_cfg: rpo.TrainConfig, eval_cfg: EvalConfig,
        table_path: Path, fig_path: Optional[Path], run_root: Path, log=print,
        table_name: str = "table2", bar_path: Optional[Path] = None,
        reuse_from: Optional[Path] = None, policy_dir: Optional[Path] = None,
        stop: training.Loop = training.Loop()) -> dict:
    """Train every condition's seeds (same-curriculum conditions side by side, vmapped),
    evaluate on the shared evaluation set, merge rows into ``table_path``, draw Fig. 4-style
    series. With ``reuse_from``, a condition whose identical run is already a row there is
    copied (marked with ``source``) instead of trained again. Every trained row's policy
    file goes to ``policy_dir`` (named by train.policy_file_name; its path in the row), and
    every row carries the provenance of the program that trained it (its own config:
    curriculum, actors). ``stop``: when a program may end before its budget (its
    stop_when_sr and plateau_calls; the run directory is each group's own)."""
    t0 = time.time()
    rows, panels, reused = [], [], []
    if reuse_from is not None:
        reused = _reused(conditions, reuse_from, env_cfg, train_cfg, eval_cfg, log)
        keys = {results.row_key(r) for r in reused}
        conditions = [c for c in conditions if c.key not in keys]
    for group in training.groups(conditions):
        log(f"== RL, {[(c.obs, c.v_max) for c in group]}, curriculum {group[0].curriculum}")
        sub = group[0].obs if len({c.obs for c in group}) == 1 else "subsets"
        run_dir = Path(run_root) / f"{sub}_obs"
        with runlock.hold(run_dir):
            clear_run(run_dir)
            out = train_and_evaluate(env_cfg, train_cfg, group, eval_cfg,
                                     dataclasses.replace(stop, run_dir=run_dir), log=log,
                                     show_rows=False)
        trained = out.rows if policy_dir is None else export_policies(
            out, [Path(policy_dir) / policy_file_name(table_name, v) for v in group])
        for cond, row, example in zip(group, trained, out.examples):
            rows.append(_annotate(dict(row, provenance=out.provenance), cond))
            panels.append((cond.name, example))
    prov = results.provenance({"conditions": list(conditions), "env": env_cfg,
                               "train": train_cfg, "eval": eval_cfg},
                              time.time() - t0, seeds=rows[0]["seeds"] if rows else [])
    rows = rows + reused  # reused rows keep the provenance of the run that produced them
    doc = results.write_table(table_path, table_name, rows, eval_cfg, env_cfg.task.p_g, prov)
    _figures(rows, panels, env_cfg, fig_path, bar_path)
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
        plots.timeseries(panels, env_cfg.task.dt, fig_path,
                   "RL with PID-equivalent actor inputs (privileged critic, curriculum), seed 0")
    if bar_path is not None and rows:
        steps = rows[0].get("env_steps_per_seed")
        plots.obs_bars(rows, bar_path, "RL actor observation subsets (privileged critic), "
                 f"v_max {rows[0]['v_max']}, {len(rows[0]['seeds'])} seeds"
                 + (f", {steps / 1e6:.1f}M env steps each" if steps else ""))


# ---- what `make ablation H=...` ends with --------------------------------------------------
ANSWERS = {"H1": ("H1",), "H2": ("H2",), "H3": ("H3",), "all": ("H1", "H2"), "obs": ("H3",)}


def verdict_lines(h: str, doc: dict, cfg: rpo.TrainConfig, preset: str, table_path: Path,
                  committed: Path = results.RESULTS_DIR, keys=None) -> list[str]:
    """The end of ``make ablation H=h``: this run's rows beside the committed rows they are
    judged against (Table I's searched PID), the hypothesis's verdict computed as the
    report computes it (hypotheses.judge: this run's rows in place of the committed
    table), its budget and seeds, and where the table went. ``keys``: this run's
    conditions' row keys (default every row of ``doc``); rows an earlier run merged into
    the same file are neither shown nor judged."""
    h = "all" if h in (None, "") else h
    if keys is not None:
        keys = set(keys)
        doc = dict(doc, rows=[r for r in doc["rows"] if results.row_key(r) in keys])
    load = lambda name: report.load(Path(committed) / name)
    t1 = load("table1.json")
    t2, t3 = (load("table2.json"), doc) if h in ("H3", "obs") else (doc, load("table3.json"))
    trained = [r for r in doc["rows"] if "source" not in r]
    against = [r for r in (t1 or {}).get("rows", []) if r["controller"] == "pid"] \
        if h in ("H1", "H2", "all") else []
    steps = max((r.get("env_steps_per_seed") or 0 for r in trained), default=0)
    budget = (f"{steps:,.0f} env steps per run ({cfg.total_env_steps:,} at most), "
              f"{cfg.num_seeds} seed(s), {preset} preset")
    if preset != "gpu":
        budget += " - indicative only: the paper's budget is 20M env steps x 5 seeds (gpu preset)"
    lines = [f"== {h}: this run's rows" + (", then Table I's searched PID (committed)" if against else ""),
             results.format_table(trained + against), ""]
    verdicts = hypotheses.judge(t1, t2, t3)
    lines += [verdicts[name].sentence for name in ANSWERS[h]]
    if h in ("H1", "H2", "all"):
        lines += ladder_lines(t1, doc, report.load(cmaes_tune.PATH), trained, ANSWERS[h])
    return lines + ["", f"Budget: {budget}.", f"Wrote {shown(table_path)} (policies beside it)."]


def ladder_lines(t1: Optional[dict], doc: dict, cma: Optional[dict], trained: list,
                 hypotheses_=("H1", "H2", "H3")) -> list[str]:
    """The gap decomposition at this run's caps (decomposition.py): this run's rows in
    place of Table II, beside the committed PID rows (Table I, the CMA-ES file), and the
    ladder's verdicts on ``hypotheses_``."""
    caps = sorted({r["v_max"] for r in trained if r["v_max"] in PID_CAPS})
    if not caps:
        return []
    ladders = decomposition.decompose(t1, doc, cma, caps)
    lines = ["", "== The gap decomposition at " + hypotheses.and_list(
        [hypotheses.cap_label(c) for c in caps]) + ": this run's rows, the committed PID rows"]
    for cap, steps in ladders.items():
        lines += ["", hypotheses.cap_label(cap), report.ladder_md(steps)]
    gone = decomposition.missing(ladders)
    lines += ["", "Missing steps:"] + [f"- {g}" for g in gone] if gone else []
    return lines + [""] + decomposition.sentences(ladders, hypotheses_)

"""``make tune-pid``: the PID gain search per cap (design/pid_search.py), its winners
committed as config (experiments/configs/pid_gains.json, with each winner's distance to
the bounds and the convergence, plotted beside it), and only then Table I's PID rows on the
evaluation set and the figure."""

from __future__ import annotations

import json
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
from ..design import cmaes_tune
from ..design.pid_search import (BOUND_MARGIN, CONTROLLER, GAINS_PATH, HAND_GAINS_PATH,
                                 SearchConfig, box_centre, episodes_per_cap, load_gains, search,
                                 stage_plan)
from ..evaluate import evaluate, example_episode, on_other_sets, summarize
from . import decomposition, hypotheses, plots


def _stack(gains_list) -> pid.PIDGains:
    return jax.tree_util.tree_map(lambda *x: jnp.stack(x), *gains_list)


def pid_rows(env_cfg: EnvConfig, gains: dict[float, pid.PIDGains], eval_cfg: EvalConfig,
             spread_seeds=SPREAD_EVAL_SEEDS, tag: str = ""):
    """Every cap's gains on the evaluation set in one batched call: (rows, traces per cap).
    Each row carries its intervals over the episodes and its values on the further
    evaluation sets of ``spread_seeds`` (results.key_row); ``tag``: the rows' key tag
    (who tuned them: "hand-tuned", "CMA-ES"; "" for Table I's searched gains)."""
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
            results.RowKey.of("pid", "pid", cap, tag=tag), [0], [summarize(ep)], episodes=[ep],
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


# ---- make tune-pid-cmaes: the second tuner ------------------------------------------------
CMAES_PATH = cmaes_tune.PATH


def _gains_tuple(g: pid.PIDGains) -> tuple:
    return float(g.kp), float(g.ti), float(g.td)


def cmaes_starts(env, cfg: cmaes_tune.CMAConfig, eval_cfg: EvalConfig, gains_path: Path,
                 hand_path: Path, log=print) -> tuple[dict, dict]:
    """The three starts per cap ({name: {cap: gains}}) and where each came from: the
    hand-tuned gains (``hand_path``, else the hand grid scored here), the box centre, the
    search's winners (``gains_path``)."""
    batch = cmaes_tune.batch_size(cfg, 3)
    if Path(hand_path).is_file():
        hand = {c: _gains_tuple(g) for c, g in load_gains(hand_path).items()}
        hand_from = Path(hand_path).name
    else:
        hand, hand_from = cmaes_tune.hand_start(env, cfg, eval_cfg, batch, log), (
            "the hand grid (pid_search.HAND_GRID) scored on the tuner's episodes")
    searched = {c: _gains_tuple(g) for c, g in load_gains(gains_path).items()}
    centre = box_centre(cfg.search)
    starts = {cmaes_tune.HAND: {c: hand[c] for c in cfg.caps},
              cmaes_tune.CENTRE: {c: centre for c in cfg.caps},
              cmaes_tune.SEARCHED: {c: searched[c] for c in cfg.caps}}
    where = {cmaes_tune.HAND: hand_from, cmaes_tune.CENTRE: "pid_search.box_centre()",
             cmaes_tune.SEARCHED: Path(gains_path).name}
    return starts, where


def run_cmaes(cfg: cmaes_tune.CMAConfig, preset: str, env_cfg: EnvConfig, eval_cfg: EvalConfig,
              out_path: Path = CMAES_PATH, gains_path: Path = GAINS_PATH,
              hand_path: Path = HAND_GAINS_PATH, rows: bool = True,
              table_path: Optional[Path] = None, log=print) -> dict:
    """``make tune-pid-cmaes``: CMA-ES from each start per cap (design/cmaes_tune.py), the
    best over starts and the hand-tuned start evaluated on the evaluation set (rows tagged
    "CMA-ES" and "hand-tuned", with ``rows``), written to ``out_path`` with the convergence
    figure beside it; where CMA-ES's row beats Table I's beyond the intervals (in
    ``table_path``, default the committed table1.json), Table I takes its gains
    (:func:`adopt_better`)."""
    t0, env = time.time(), pid_env(env_cfg)
    n_gen = cmaes_tune.generations(cfg)
    log(f"CMA-ES over log gains, v_max in {cfg.caps} ({preset} preset): population "
        f"{cfg.popsize}, {n_gen} generations x {cfg.episodes} training episodes = "
        f"{n_gen * cfg.popsize * cfg.episodes:,} candidate-episodes per start and cap "
        f"(the gain search: {episodes_per_cap(cfg.search):,} per cap)")
    starts, where = cmaes_starts(env, cfg, eval_cfg, gains_path, hand_path, log)
    found = cmaes_tune.tune(env, cfg, eval_cfg, starts, log)
    best = {cap: {"from": s, **r} for cap, (s, r) in cmaes_tune.best_of_starts(found).items()}
    doc = {"tuner": cmaes_tune.TUNER, "parameters": "log Kp, log Ti, log Td",
           "objective": "SR% - FR% - 0.1*CONT_s on training initial states",
           "training_seed": PID_SEARCH_SEEDS[1], "episodes": cfg.episodes,
           "search_budget_per_cap": episodes_per_cap(cfg.search), "generations": n_gen,
           "bounds": {k: list(map(float, np.exp(b))) for k, b in
                      zip(cfg.search.box, cmaes_tune.log_bounds(cfg))},
           "starts": where, "results": found, "best": best, "preset": preset}
    if rows:
        caps = [float(c) for c in cfg.caps]
        pick = lambda src: {c: pid.PIDGains.make(*src(c)) for c in caps}
        hand_rows, _ = pid_rows(env_cfg, pick(lambda c: starts[cmaes_tune.HAND][c]), eval_cfg,
                                tag=cmaes_tune.HAND)
        cma_rows, _ = pid_rows(env_cfg, pick(lambda c: tuple(best[f"{c:g}"]["gains"].values())),
                               eval_cfg, tag=cmaes_tune.TUNER)
        doc["rows"] = hand_rows + cma_rows
        log(results.format_table(doc["rows"]))
        prov = results.provenance({"cmaes": cfg, "env": env_cfg, "eval": eval_cfg},
                                  time.time() - t0, seeds=[0])
        doc["adopted"] = adopt_better(cma_rows, best, table_path or results.RESULTS_DIR / "table1.json",
                                      gains_path, eval_cfg, env_cfg.task.p_g, prov, log)
    doc["provenance"] = results.provenance({"cmaes": cfg, "env": env_cfg, "eval": eval_cfg},
                                           time.time() - t0, seeds=list(PID_SEARCH_SEEDS))
    results.atomic_write_json(out_path, doc)
    plots.cmaes_convergence(doc["results"], search_curves(json.loads(Path(gains_path).read_text())),
                            Path(out_path).with_name("pid_cmaes_convergence.png"),
                            f"CMA-ES ({preset} preset) and the gain search: best objective "
                            "vs candidate-episodes")
    return doc


def search_curves(search_doc: dict) -> dict:
    """{cap: {"first rung": [[candidate-episodes, best]], "last rung and refinement": ...}}
    of a gains file: its convergence placed at what each candidate cost (the first rung on
    its own episodes; the last rung and the refinement on the tuner's episodes, after every
    earlier rung's cost)."""
    cfg = (search_doc.get("provenance") or {}).get("config", {}).get("search", {})
    plan = search_doc.get("rungs") or cfg.get("rungs") or (
        (cfg["candidates"], cfg["episodes_stage1"]), (cfg["finalists"], cfg["episodes_stage2"]))
    before = sum(n * e for n, e in plan[:-1])
    e1, e2 = plan[0][1], plan[-1][1]
    out = {}
    for cap, c in search_doc["convergence"].items():
        out[cap] = {"first rung": [[(i + 1) * e1, v] for i, v in enumerate(c["stage1"])],
                    "last rung and refinement": [[before + (j + 1) * e2, v] for j, v in
                                                 enumerate(c["stage2_and_refinement"])]}
    return out


def adopt_better(cma_rows: list, best: dict, table_path: Path, gains_path: Path,
                 eval_cfg: EvalConfig, p_g: float, prov: dict, log=print) -> list:
    """Table I's PID row at a cap takes CMA-ES's gains where decomposition.best_pid (the
    rule: beyond the intervals) picks them: the row, re-keyed as Table I's and naming its
    tuner, merged into ``table_path``, and the gains (with their tuner) into ``gains_path``.
    Returns the caps adopted."""
    t1 = json.loads(Path(table_path).read_text()) if Path(table_path).is_file() else None
    adopted = []
    for r in cma_rows:
        tuner, _ = decomposition.best_pid(hypotheses.row_of(t1, "pid", "pid", r["v_max"]),
                                          {cmaes_tune.TUNER: r})
        if tuner == cmaes_tune.TUNER:
            key = results.RowKey.of("pid", "pid", r["v_max"])
            adopted.append(dict(r, name=key.label, tag="", tuner=cmaes_tune.TUNER, provenance=prov))
    if not adopted:
        return []
    results.write_table(table_path, "table1", adopted, eval_cfg, p_g, prov)
    gains = json.loads(Path(gains_path).read_text())
    for r in adopted:
        cap = f"{r['v_max']:g}"
        gains["gains"][cap] = dict(r["gains"], train_score=best[cap]["objective"],
                                   tuner=cmaes_tune.TUNER, provenance=prov)
    results.atomic_write_json(gains_path, gains)
    log(f"Table I's PID rows at v_max {[r['v_max'] for r in adopted]} take CMA-ES's gains "
        f"(beyond the intervals): {Path(table_path).name}, {Path(gains_path).name}")
    return [r["v_max"] for r in adopted]


def cmaes_paths(out_dir: Optional[Path]) -> dict:
    """run_cmaes's paths under ``out_dir`` (None: the committed ones): the CMA-ES file, and
    copies of the committed gains (its starts) and Table I (what it may adopt into)."""
    if out_dir is None:
        return {}
    out_dir.mkdir(parents=True, exist_ok=True)
    kw = {"out_path": out_dir / CMAES_PATH.name, "gains_path": out_dir / GAINS_PATH.name,
          "table_path": out_dir / "table1.json"}
    for src, name in ((GAINS_PATH, "gains_path"), (results.RESULTS_DIR / "table1.json", "table_path")):
        results.atomic_write_bytes(kw[name], Path(src).read_bytes())
    return kw

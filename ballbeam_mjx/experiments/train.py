"""The training job (``make train``, ``make train-gpu``) and training-then-evaluation for
the ablations: the library's loop (training.train) with progress lines and TensorBoard,
then every run on the evaluation set, then the table row, policy file and figures.
"""

from __future__ import annotations

import dataclasses
import re
import shutil
import time
from pathlib import Path
from typing import Callable, NamedTuple, Optional, Sequence

import jax
import numpy as np

from .. import checkpoint, faults, results, rpo, runlock, training
from ..cap import VelocityCap
from ..config import EnvConfig, EvalConfig, to_dict
from ..constants import MONITOR_SEED
from ..evaluate import evaluate, example_episode, summarize
from ..policy import export_policy
from ..tensorboard import TensorBoard
from . import plots

# What a run directory holds besides its checkpoints; --fresh removes these too.
RUN_OUTPUTS = ("table1.json", "*.msgpack", "rl_*.json", "*.png", "tensorboard")


def progress_printer(cfg: rpo.TrainConfig, n_runs: int, log=print) -> Callable:
    """The progress line of each jitted call (a ``training.train`` progress_fn)."""
    per_call = cfg.iterations_per_call * cfg.steps_per_iteration * n_runs

    def show(call, metrics, sr, history):
        m = {k: np.asarray(v)[:, -1] for k, v in metrics.items()}
        log(f"[{call:>4}/{cfg.num_calls}] steps {history['env_steps'][-1]:>12,.0f}"
            f"  {per_call / history['train_call_s'][-1]:>10,.0f} steps/s"
            f"  reward/step {np.mean(history['reward_per_step'][-1]):7.3f}"
            f"  ep return {np.mean(m['episode_return']):8.2f}"
            f"  fail {100 * np.mean(m['failure_rate']):5.1f}%  e_goal {float(m['e_goal'][0]):.2f}"
            f"  KL {np.mean(history['approx_kl'][-1]):.2e}"
            f" clip {100 * np.mean(history['clip_fraction'][-1]):4.1f}%"
            f" EV {np.mean(history['explained_variance'][-1]):5.2f}"
            f"  eval SR {np.mean(sr):5.1f}% (per run {' '.join(f'{x:.0f}' for x in sr)};"
            f" SE {np.mean(history['eval_se_mm'][-1]):.1f} mm, CONT {np.mean(history['eval_cont_s'][-1]):.2f} s;"
            f" {history['eval_call_s'][-1]:.1f} s)  at {history['wall_s'][-1]:.0f} s")

    return show


def monitor_config(eval_cfg: EvalConfig, train_cfg: rpo.TrainConfig) -> EvalConfig:
    """The monitoring evaluation after each call: the protocol's length, the training
    config's episode count, its own seed (the evaluation set is for the final result)."""
    return dataclasses.replace(eval_cfg, episodes=train_cfg.eval_episodes, seed=MONITOR_SEED)


def _fan_out(*fns) -> Callable:
    return lambda *args: [f(*args) for f in fns]


SATURATED = 0.9999  # |a| >= this x a_max: a saturated step (the share the rows record)
# The law an RL-PID row is evaluated by: its policy's deterministic action (rpo.pid_mean).
PID_LAW = "a = a_max tanh(u), u = (Kp e' + Kp dt/Ti e + Kp Td/dt e'') / a_max"


def saturated_share(a, a_max: float) -> np.ndarray:
    """Per run, the share of evaluation steps whose increment has |a| >= SATURATED a_max:
    ``a`` [runs, episodes, T+1] (evaluate's trace, its step 0 the start's zero). A step
    after an episode's early end holds 0 and counts as unsaturated."""
    a = np.abs(np.asarray(a)[..., 1:])
    return np.mean(a >= SATURATED * a_max, axis=(-2, -1))


def _learned(res: training.TrainResult, variant: int, ns: int, sat: np.ndarray) -> dict:
    """A linear or PID actor's learned incremental-PID gains per seed (rpo.learned_gains,
    the end of its training), its share of saturated steps per seed in the evaluation, and
    a PID actor's start and law."""
    v = res.runs.variants[variant]
    if v.actor not in ("linear", "pid"):
        return {}
    task = res.env.cfg.task
    per_seed = [rpo.learned_gains(jax.tree_util.tree_map(lambda x: x[variant * ns + s], res.params),
                                  v.actor, task.dt, task.a_max) for s in range(ns)]
    out = {"learned_pid": {k: [g[k] for g in per_seed] for k in per_seed[0]},
           "saturated_share": [float(x) for x in sat[variant * ns:(variant + 1) * ns]]}
    if v.pid_start:
        out["pid_start"] = dict(zip(("kp", "ti", "td"), v.pid_start))
    if v.actor == "pid":
        out["pid_law"] = PID_LAW
    return out


def evaluate_runs(res: training.TrainResult, eval_cfg: EvalConfig):
    """Every run on the evaluation set at once: (rows per variant, example episode index,
    one example trace per variant, wall seconds)."""
    t0 = time.time()
    per_ep, traces = evaluate(res.env, res.controller, res.params, eval_cfg, keep_traces=True,
                              batch_params=True, v_max=res.runs.caps)
    faults.point("final_eval")
    episodes = [{k: np.asarray(v[s]) for k, v in per_ep.items()} for s in range(res.runs.n)]
    per_run = [summarize(ep) for ep in episodes]
    ns, steps = len(res.runs.seeds), res.history["env_steps"][-1] if res.history["env_steps"] else 0
    traces = jax.tree_util.tree_map(np.asarray, traces)
    sat = saturated_share(traces["a"], res.env.cfg.task.a_max)
    rows = [results.key_row(v.key, res.runs.seeds, per_run[i * ns:(i + 1) * ns],
                            episodes=episodes[i * ns:(i + 1) * ns], env_steps_per_seed=steps,
                            **_learned(res, i, ns, sat))
            for i, v in enumerate(res.runs.variants)]
    k = example_episode(traces["e"][0])
    examples = [jax.tree_util.tree_map(lambda x: x[i * ns, k], traces)
                for i in range(len(res.runs.variants))]
    return rows, k, examples, time.time() - t0


def train_runs(env_cfg: EnvConfig, train_cfg: rpo.TrainConfig,
               variants: Sequence[training.Variant], eval_cfg: EvalConfig,
               loop: training.Loop = training.Loop(), logdir: Optional[Path] = None,
               log=print) -> training.TrainResult:
    """Train one group of variants, monitored on ``eval_cfg``'s protocol: the header line,
    a progress line per call, TensorBoard events under ``logdir``."""
    n_runs = len(variants) * train_cfg.num_seeds
    log(f"training {n_runs} run(s) ({train_cfg.num_seeds} seed(s) x "
        f"{[(v.obs, v.v_max) for v in variants]}) x {train_cfg.num_envs} envs, "
        f"{train_cfg.num_calls * train_cfg.iterations_per_call * train_cfg.steps_per_iteration:,}"
        f" env steps each, on {results.device_name()}")
    fns = [progress_printer(train_cfg, n_runs, log)]
    board = TensorBoard(logdir, train_cfg.iterations_per_call) if logdir is not None else None
    fns += [board] if board is not None else []
    monitor = monitor_config(eval_cfg, train_cfg)
    return training.train(env_cfg, train_cfg, variants, monitor, _fan_out(*fns), loop)


def run_provenance(res: training.TrainResult, variants: Sequence[training.Variant],
                   t0: float, eval_cfg: Optional[EvalConfig] = None, **extra) -> dict:
    """A training result's provenance: its env, train (and eval) config, variants, seeds,
    wall time since ``t0``, training and compile seconds, and ``extra``."""
    config = {"env": res.env.cfg, "train": res.cfg}
    config.update({"eval": eval_cfg} if eval_cfg is not None else {})
    config["variants"] = list(variants)
    prov = results.provenance(config, time.time() - t0, seeds=res.runs.seeds)
    prov.update({"train_wall_s": round(res.train_wall_s, 2), "compile_s": res.compile_s, **extra})
    return prov


class Evaluated(NamedTuple):
    """What :func:`train_and_evaluate` returns, as Brax's ``train()`` returns (make_policy,
    params, metrics): the training result and, unless it stopped early (``stopped``), the
    evaluation of every run."""

    result: training.TrainResult  # the trained state, history, env, config and runs
    rows: tuple = ()  # one table row per variant (results.key_row), its seeds' metrics
    provenance: Optional[dict] = None  # the rows' (run_provenance)
    example_index: Optional[int] = None  # the evaluation episode the examples show
    examples: tuple = ()  # per variant, that episode's trace of its first seed

    @property
    def stopped(self) -> bool:
        """Ended by stop_after_calls: a checkpoint holds the state, nothing was evaluated."""
        return self.result.stopped

    @property
    def history(self) -> dict:
        return self.result.history

    @property
    def compile_s(self) -> Optional[float]:
        return self.result.compile_s


def train_and_evaluate(env_cfg: EnvConfig, train_cfg: rpo.TrainConfig,
                       variants: Sequence[training.Variant], eval_cfg: EvalConfig,
                       loop: training.Loop = training.Loop(), logdir: Optional[Path] = None,
                       log=print, show_rows: bool = True) -> Evaluated:
    """Train one group of variants, evaluate every run; nothing is written but checkpoints
    and TensorBoard events. ``show_rows``: log the rows' table (a caller that shows them
    itself says no). With ``loop.run_dir``, the caller holds it (runlock.hold)."""
    t0 = time.time()
    res = train_runs(env_cfg, train_cfg, variants, eval_cfg, loop, logdir, log)
    if res.stopped:
        log("stopping early as asked; continue with --resume")
        return Evaluated(res)
    if len(res.history["eval_sr"]) < res.cfg.num_calls and res.history["eval_sr"]:
        why = [f"monitoring SR >= {loop.stop_when_sr:g}%"] if loop.stop_when_sr is not None else []
        why += [f"no gain of {training.PLATEAU_GAIN:g} SR points in {loop.plateau_calls} calls"
                ] if loop.plateau_calls else []
        log(f"ended early, every run done ({' or '.join(why)}) after "
            f"{res.history['env_steps'][-1]:,.0f} env steps; the final evaluation follows")
    rows, k, examples, eval_wall = evaluate_runs(res, eval_cfg)
    prov = run_provenance(res, variants, t0, eval_cfg, eval_wall_s=round(eval_wall, 2))
    if show_rows:
        log(results.format_table(rows))
    return Evaluated(res, tuple(rows), prov, k, tuple(examples))


def clear_run(run_dir: Path) -> None:
    """``--fresh``: the run directory's checkpoints and the results an earlier run left.
    The caller holds the directory (runlock.hold): never under a run still going."""
    run_dir = Path(run_dir)
    runlock.require(run_dir)
    checkpoint.clear(run_dir)
    for pattern in RUN_OUTPUTS:
        for p in run_dir.glob(pattern):
            shutil.rmtree(p) if p.is_dir() else p.unlink()


@dataclasses.dataclass(frozen=True)
class Outputs:
    """Where the job writes (None: not written)."""

    table: Optional[Path] = None
    policy: Optional[Path] = None
    curve: Optional[Path] = None
    timeseries: Optional[Path] = None


def policy_file_name(table: str, v: training.Variant) -> str:
    """The policy file of a table's row, e.g. table2_linear_pid_vmax0.1.msgpack,
    table5_mlp_pid_vmax0.5_memory4.msgpack, table2_pid_pid_vmax0.3_from-the-searched-gains
    .msgpack (RL-PID rows differ by their start, named by the tag)."""
    cap = VelocityCap.parse(v.v_max).slug
    memory = f"_memory{v.history}" if v.history else ""
    start = "_" + re.sub(r"[^a-z0-9]+", "-", v.tag.lower()).strip("-") if v.pid_start else ""
    return f"{table}_{v.actor}_{v.obs.replace('+', '-')}_{cap}{memory}{start}.msgpack"


def write_policies(res: training.TrainResult, paths: Sequence[Path], prov: dict) -> None:
    """One policy file per variant of a training result, its seeds stacked."""
    ns = len(res.runs.seeds)
    for i, (v, path) in enumerate(zip(res.runs.variants, paths)):
        params = jax.tree_util.tree_map(lambda x: x[i * ns:(i + 1) * ns], res.params)
        env_cfg = dataclasses.replace(res.env.cfg, task=dataclasses.replace(
            res.env.cfg.task, v_max=v.v_max))  # the file's default cap: the variant's
        export_policy(path, env_cfg, res.cfg, params, res.runs.seeds, prov)


def export_policies(out: Evaluated, paths: Sequence[Path]) -> list[dict]:
    """One policy file per variant (its seeds stacked); returns the rows, each with its
    ``policy`` key: the file, relative to the repository, so every RL row can be
    re-evaluated (make eval). ``out`` is left as it was."""
    write_policies(out.result, paths, out.provenance)
    return [dict(row, policy=to_dict(Path(path).resolve()))
            for row, path in zip(out.rows, paths, strict=True)]


def write_outputs(out: Evaluated, eval_cfg: EvalConfig, where: Outputs,
                  table_name: str = "table1") -> None:
    """The policy file, the table row and the figures of a finished run."""
    res, rows, prov = out.result, list(out.rows), out.provenance
    if where.policy is not None:
        rows = export_policies(out, [where.policy])
    if where.table is not None:
        results.write_table(where.table, table_name, rows, eval_cfg, res.env.cfg.task.p_g, prov)
    hist = res.history
    if where.curve is not None and hist["env_steps"]:
        plots.learning_curve(hist["env_steps"], np.asarray(hist["reward_per_step"]),
                             np.asarray(hist["eval_sr"]), where.curve,
                             f"RPO, {rows[0]['name']}, {res.runs.n} run(s)")
    if where.timeseries is not None:
        plots.timeseries([(f"{r['name']}, seed {res.runs.seeds[0]}", ex)
                          for r, ex in zip(rows, out.examples)], res.env.cfg.task.dt,
                         where.timeseries, f"RL policy on evaluation episode {out.example_index}")


def run(env_cfg: EnvConfig, train_cfg: rpo.TrainConfig, variant: training.Variant,
        eval_cfg: EvalConfig, run_dir: Path, where: Outputs, resume: bool = False,
        fresh: bool = False, stop_after_calls: Optional[int] = None,
        stop_when_sr: Optional[float] = None, logdir: Optional[Path] = None,
        log=print) -> Evaluated:
    """The ``make train`` job: one variant's seeds, then its row, policy and figures.
    ``stop_when_sr``: end training once every seed's monitoring SR reaches it (the final
    evaluation still runs). TensorBoard events go to ``logdir`` (default: the run
    directory's tensorboard/).

    The run directory is held for the whole job, here and only here (runlock: a second
    process is refused at once; clearing and training require the hold), and every output
    folder is checked writable before the first training call.
    ``resume`` continues from the newest complete checkpoint; from the final one (a run
    killed in its evaluation or while writing) it evaluates and writes again."""
    if resume and not Path(run_dir).is_dir():  # said before any folder is made
        raise checkpoint.nothing_to_resume(run_dir)
    logdir = logdir or Path(run_dir) / "tensorboard"
    with runlock.hold(run_dir):
        outputs = (where.table, where.policy, where.curve, where.timeseries)
        results.check_writable([run_dir, logdir] + [p.parent for p in outputs if p is not None])
        if fresh:
            clear_run(run_dir)
        loop = training.Loop(run_dir=run_dir, resume=resume, stop_after_calls=stop_after_calls,
                             stop_when_sr=stop_when_sr)
        out = train_and_evaluate(env_cfg, train_cfg, [variant], eval_cfg, loop,
                                 logdir=logdir, log=log)
        if not out.stopped:
            write_outputs(out, eval_cfg, where)
    return out

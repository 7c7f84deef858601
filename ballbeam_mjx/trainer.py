"""The training job (``make train``): seeds vmapped in one program, progress lines,
orbax checkpoints with resume, then the evaluation-set table row, plots and the policy file.

The training maths is in rpo.py; this module is the loop a person watches.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import json
import shutil
import time
from pathlib import Path
from typing import Optional, Sequence

import flax.serialization
import jax
import jax.numpy as jnp
import numpy as np

from . import results, rpo
from .config import (OBS_MODES, REPO_ROOT, ConfigError, EnvConfig, EvalConfig, TaskConfig,
                     obs_mask, to_dict)
from .env import BallBeamEnv
from .evaluate import evaluate, summarize

RUNS_DIR = REPO_ROOT / "runs"
POLICY_DIR = results.RESULTS_DIR / "policies"


# ---- checkpoints ------------------------------------------------------------------------
def _checkpointer():
    import orbax.checkpoint as ocp
    return ocp.StandardCheckpointer()


def checkpoint_dirs(run_dir: Path) -> list[Path]:
    run_dir = Path(run_dir)
    if not run_dir.is_dir():
        return []
    found = [p for p in run_dir.glob("ckpt_*") if p.is_dir() and p.name[5:].isdigit()]
    return sorted(found, key=lambda p: int(p.name[5:]))


def _saved(ts) -> dict:
    """What a checkpoint holds: learner state and counters. Not the env state: episodes
    restart fresh on resume (and orbax cannot store MJX's zero-size arrays)."""
    return {"params": ts.params, "opt_state": ts.opt_state, "normalizer": ts.normalizer,
            "key": ts.key, "iteration": ts.iteration, "env_steps": ts.env_steps}


def save_checkpoint(run_dir: Path, call: int, ts, history: dict, meta: dict, keep: int = 2) -> None:
    """Orbax writes into a temporary folder and renames it: a crash never leaves half a
    checkpoint. The history (progress lines) is written beside it, atomically, after."""
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    path = run_dir / f"ckpt_{call:06d}"
    if path.exists():
        shutil.rmtree(path)
    ckptr = _checkpointer()
    ckptr.save(path.resolve(), _saved(ts))
    ckptr.wait_until_finished()
    results.atomic_write_json(path.with_suffix(".json"), {"call": call, "history": history, **meta})
    for old in checkpoint_dirs(run_dir)[:-keep]:
        shutil.rmtree(old, ignore_errors=True)
        old.with_suffix(".json").unlink(missing_ok=True)


def load_checkpoint(run_dir: Path, abstract_ts, meta: dict):
    """(call, saved dict, history) of the newest checkpoint; a clear error if none or corrupt."""
    dirs = checkpoint_dirs(run_dir)
    if not dirs:
        raise ConfigError(f"no checkpoint to resume in {run_dir}")
    path = dirs[-1]
    side = path.with_suffix(".json")
    try:
        info = json.loads(side.read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise ConfigError(f"corrupt checkpoint {path}: cannot read {side.name} ({err})") from err
    if info.get("config") != meta["config"]:
        raise ConfigError(f"checkpoint {path} was made with another config: resume with the "
                          "same options, or start over with --fresh")
    try:
        saved = _checkpointer().restore(path.resolve(), _saved(abstract_ts))
    except Exception as err:  # orbax raises many types for damaged files
        msg = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise ConfigError(f"corrupt or incompatible checkpoint {path}: {msg}") from err
    saved = jax.tree_util.tree_map(jnp.asarray, saved)
    return int(info["call"]), saved, info["history"]


# ---- the policy file (small, one file, committed) ---------------------------------------
def export_policy(path: Path, env_cfg: EnvConfig, train_cfg: rpo.TrainConfig, params,
                  seeds: list[int], prov: dict) -> None:
    """Policy parameters of every seed (stacked) as msgpack, plus a JSON sidecar."""
    path = Path(path)
    state = flax.serialization.to_state_dict(jax.device_get(params))
    results.atomic_write_bytes(path, flax.serialization.msgpack_serialize(state))
    results.atomic_write_json(path.with_suffix(".json"), {
        "env": to_dict(env_cfg), "train": to_dict(train_cfg), "seeds": seeds,
        "provenance": prov})


def _env_cfg_from_dict(d: dict) -> EnvConfig:
    from .config import GeometricConfig, PhysicsConfig, RewardConfig

    def build(cls, values):
        kw = {}
        for f in dataclasses.fields(cls):
            if f.name in values:
                v = values[f.name]
                kw[f.name] = tuple(tuple(x) if isinstance(x, list) else x for x in v) \
                    if isinstance(v, list) else v
        return cls(**kw)

    physics = build(PhysicsConfig, {k: v for k, v in d["physics"].items() if k != "mjcf_path"})
    return EnvConfig(physics=physics, geometric=build(GeometricConfig, d["geometric"]),
                     task=build(TaskConfig, d["task"]), reward=build(RewardConfig, d["reward"]))


def load_policy(path: Path):
    """(env, policy controller, stacked params, seeds, sidecar) from an exported policy."""
    path = Path(path)
    side = path.with_suffix(".json")
    if not path.is_file() or not side.is_file():
        raise ConfigError(f"no policy at {path} (needs {path.name} and {side.name}): run `make train`")
    try:
        meta = json.loads(side.read_text())
        env_cfg = _env_cfg_from_dict(meta["env"])
        train_cfg = rpo.TrainConfig(**{k: (tuple(v) if isinstance(v, list) else v)
                                       for k, v in meta["train"].items() if k != "curriculum"})
        env = BallBeamEnv(env_cfg)
        t = rpo.make_trainer(env, dataclasses.replace(train_cfg, num_envs=train_cfg.num_minibatches))
        nets = t.nets
        seeds = meta["seeds"]
        template = jax.vmap(lambda k: rpo.policy_params(t.init(k)))(
            jax.random.split(jax.random.PRNGKey(0), len(seeds)))
        state = flax.serialization.msgpack_restore(path.read_bytes())
        if "2" not in state:  # files written before observation masks: the full mask
            state["2"] = np.ones((len(seeds), 8), np.float32)
        params = flax.serialization.from_state_dict(jax.device_get(template), state)
        params = jax.tree_util.tree_map(jnp.asarray, params)
    except ConfigError:
        raise
    except Exception as err:
        msg = str(err).splitlines()[0] if str(err) else type(err).__name__
        raise ConfigError(f"corrupt policy file {path}: {msg}") from err
    return env, rpo.make_policy_controller(env, nets), params, seeds, meta


# ---- several GPUs -------------------------------------------------------------------------
def shard_runs(tree, n_runs: int):
    """Spread the independent runs (seeds x caps: the leading axis of every leaf) over all
    local devices with a 1-D mesh; jit then partitions the vmapped program with no
    communication. One device, or a run count the devices do not divide: left as is."""
    devices = jax.local_devices()
    if len(devices) < 2 or n_runs % len(devices):
        return tree
    from jax.sharding import Mesh, NamedSharding, PartitionSpec
    sharding = NamedSharding(Mesh(np.asarray(devices), ("runs",)), PartitionSpec("runs"))
    return jax.tree_util.tree_map(
        lambda x: jax.device_put(x, sharding)
        if isinstance(x, jax.Array) and x.ndim and x.shape[0] == n_runs else x, tree)


# ---- the job ------------------------------------------------------------------------------
def row_name(obs: str, v_max: Optional[float]) -> str:
    """The table name of an RL row, e.g. 'RL (pid obs), v_max 0.1' or 'RL (full obs), no cap'."""
    cap = "no cap" if v_max is None else f"v_max {v_max:g}"
    return f"RL ({obs} obs), {cap}"


def rl_row_name(task: TaskConfig, v_max="task") -> str:
    return row_name(task.obs_mode, task.v_max if v_max == "task" else v_max)


def run(env_cfg: EnvConfig, train_cfg: rpo.TrainConfig, eval_cfg: EvalConfig, run_dir: Path,
        resume: bool = False, fresh: bool = False, table: Optional[Path] = None,
        policy_path: Optional[Path] = None, curve_path: Optional[Path] = None,
        timeseries_path: Optional[Path] = None, stop_after_calls: Optional[int] = None,
        stop_when_sr: Optional[float] = None, caps: Optional[Sequence[Optional[float]]] = None,
        obs: Optional[Sequence[str]] = None, table_name: str = "table1",
        overlap_compile: Optional[bool] = None, log=print) -> dict:
    """Train ``num_seeds`` seeds for each variant as one vmapped program, evaluate every
    run, write results. A variant is a velocity cap (``caps``) and, with ``obs`` beside it,
    an actor observation subset: with the env's obs_mode "full", a subset is a 0/1 mask
    over the full 8 (absent signals read 0, so different subsets share one program).

    ``stop_after_calls`` ends the job early (after a checkpoint), as an interruption would.
    ``stop_when_sr`` ends training once every run's quick evaluation reaches that SR (bench).
    ``overlap_compile`` compiles the quick evaluator beside the first training call (default:
    on an accelerator only; on 2 CPU cores the two compiles compete and it was slower).
    Returns rows (one per cap), history, provenance, and one example trajectory per cap.
    """
    t_start = time.time()
    train_cfg.validate()
    eval_cfg.validate()
    run_dir = Path(run_dir)
    env = BallBeamEnv(env_cfg)
    tr = rpo.make_trainer(env, train_cfg)
    nets = tr.nets
    caps = [env_cfg.task.v_max] if caps is None else list(caps)
    obs = [env_cfg.task.obs_mode] * len(caps) if obs is None else list(obs)
    if len(obs) != len(caps):
        raise ConfigError(f"{len(obs)} observation subsets for {len(caps)} caps")
    for o in obs:
        if o != env_cfg.task.obs_mode and (env_cfg.task.obs_mode != "full" or o not in OBS_MODES):
            raise ConfigError(f"observation subset {o!r} needs task.obs_mode 'full' "
                              f"(got {env_cfg.task.obs_mode!r}) and one of {sorted(OBS_MODES)}")
    seeds = train_cfg.seeds
    n_runs = len(caps) * len(seeds)
    run_caps = jnp.asarray([np.inf if c is None else c for c in caps for _ in seeds], jnp.float32)
    run_masks = jnp.asarray([obs_mask(o) if o != env_cfg.task.obs_mode else np.ones(8, np.float32)
                             for o in obs for _ in seeds])
    meta = {"config": {"env": to_dict(env_cfg), "train": to_dict(train_cfg), "caps": caps,
                       **({"obs": obs} if len(set(obs)) > 1 or obs[0] != env_cfg.task.obs_mode else {})},
            "seeds": seeds}

    if checkpoint_dirs(run_dir) and not (resume or fresh):
        raise ConfigError(f"{run_dir} already holds checkpoints: pass --resume to continue "
                          "that run or --fresh to start over")
    if fresh and run_dir.exists():
        for p in checkpoint_dirs(run_dir):
            shutil.rmtree(p, ignore_errors=True)
            p.with_suffix(".json").unlink(missing_ok=True)

    v_init = jax.jit(jax.vmap(tr.init))
    keys = jnp.concatenate([rpo.seed_keys(train_cfg)] * len(caps))
    history = {"env_steps": [], "reward_per_step": [], "episode_return": [], "eval_sr": [],
               "failure_rate": [], "wall_s": [], "train_call_s": [], "eval_call_s": []}
    start_call = 0
    if resume:
        abstract = jax.eval_shape(v_init, keys, run_caps, run_masks)
        start_call, saved, history = load_checkpoint(run_dir, abstract, meta)
        for k in ("train_call_s", "eval_call_s"):  # absent from older checkpoints
            history.setdefault(k, [])
        ts = v_init(keys, run_caps, run_masks).replace(**saved)
        ts = jax.jit(jax.vmap(tr.reset_envs))(ts)
        log(f"resumed {run_dir} at call {start_call}/{train_cfg.num_calls} "
            f"({int(np.max(np.asarray(ts.env_steps)))} env steps per seed)")
    else:
        ts = v_init(keys, run_caps, run_masks)
    ts = shard_runs(ts, n_runs)
    if len(jax.local_devices()) > 1:
        log(f"{n_runs} runs over {len(jax.local_devices())} devices"
            + ("" if n_runs % len(jax.local_devices()) == 0 else " (not divisible: one device)"))

    def chunk(ts):
        return jax.lax.scan(lambda s, _: tr.iterate(s), ts, None,
                            length=train_cfg.iterations_per_call)

    chunk = jax.jit(jax.vmap(chunk))
    controller = rpo.make_policy_controller(env, nets)
    quick_eval_cfg = dataclasses.replace(eval_cfg, episodes=train_cfg.eval_episodes)

    def quick_eval(ts):
        per_ep, _ = evaluate(env, controller, rpo.policy_params(ts), quick_eval_cfg,
                             batch_params=True, v_max=run_caps)
        return [summarize({k: v[s] for k, v in per_ep.items()})["SR"] for s in range(n_runs)]

    what = f"caps {caps}" if len(set(obs)) == 1 else f"variants {list(zip(obs, caps))}"
    log(f"training {n_runs} run(s) ({len(seeds)} seed(s) x {what}) x {train_cfg.num_envs} envs, "
        f"{train_cfg.num_calls * train_cfg.iterations_per_call * train_cfg.steps_per_iteration:,} "
        f"env steps each, actor obs '{'/'.join(dict.fromkeys(obs))}', on {results.device_name()}")
    compile_s = None
    t_loop = time.time()
    per_call = train_cfg.iterations_per_call * train_cfg.steps_per_iteration * n_runs
    # The evaluator compiles (and runs once, result unused) in a second thread while the
    # first training call compiles: the two programs are independent and XLA compiles
    # without the GIL, so the first call can cost about the larger compile, not the sum.
    if overlap_compile is None:
        overlap_compile = jax.default_backend() != "cpu"
    warm_eval = None
    if overlap_compile and start_call < train_cfg.num_calls:
        pool = concurrent.futures.ThreadPoolExecutor(max_workers=1)
        warm_eval = pool.submit(quick_eval, ts)
        pool.shutdown(wait=False)
    for call in range(start_call, train_cfg.num_calls):
        t0 = time.time()
        ts, metrics = chunk(ts)
        jax.block_until_ready(ts)
        dt_call = time.time() - t0
        if compile_s is None:
            compile_s = dt_call
        t1 = time.time()
        if warm_eval is not None:
            warm_eval.result()  # re-raises what the warm-up raised
            warm_eval = None
        sr = quick_eval(ts)  # Python floats: blocks until the evaluation is done
        dt_eval = time.time() - t1
        m = {k: np.asarray(v)[:, -1] for k, v in metrics.items()}
        history["env_steps"].append(float(np.asarray(ts.env_steps)[0]))
        history["reward_per_step"].append([float(x) for x in np.asarray(metrics["reward_per_step"]).mean(1)])
        history["episode_return"].append([float(x) for x in m["episode_return"]])
        history["failure_rate"].append([float(x) for x in m["failure_rate"]])
        history["eval_sr"].append([float(x) for x in sr])
        history["wall_s"].append(time.time() - t_start)
        history["train_call_s"].append(dt_call)  # the first call includes the compile
        history["eval_call_s"].append(dt_eval)  # the first includes the evaluator's compile
        log(f"[{call + 1:>4}/{train_cfg.num_calls}] steps {history['env_steps'][-1]:>12,.0f}"
            f"  {per_call / dt_call:>10,.0f} steps/s  reward/step {np.mean(history['reward_per_step'][-1]):7.3f}"
            f"  ep return {np.mean(m['episode_return']):8.2f}  fail {100 * np.mean(m['failure_rate']):5.1f}%"
            f"  e_goal {float(m['e_goal'][0]):.2f}  eval SR {np.mean(sr):5.1f}%"
            f" (per run {' '.join(f'{x:.0f}' for x in sr)})")
        solved = stop_when_sr is not None and min(sr) >= stop_when_sr
        last = call + 1 == train_cfg.num_calls or solved
        if last or (call + 1) % train_cfg.checkpoint_every == 0:
            save_checkpoint(run_dir, call + 1, ts, history, meta)
        if stop_after_calls is not None and call + 1 - start_call >= stop_after_calls and not last:
            log(f"stopping after {stop_after_calls} call(s) as asked; resume with --resume")
            return {"stopped": True, "ts": ts, "history": history}
        if solved:
            break
    train_wall = time.time() - t_loop

    # Final evaluation on the fixed evaluation set, every run at once.
    params = rpo.policy_params(ts)
    t_eval = time.time()
    per_ep, traces = evaluate(env, controller, params, eval_cfg, keep_traces=True,
                              batch_params=True, v_max=run_caps)
    per_run = [summarize({k: v[s] for k, v in per_ep.items()}) for s in range(n_runs)]
    eval_wall = time.time() - t_eval
    steps = history["env_steps"][-1] if history["env_steps"] else 0
    ns = len(seeds)
    rows = [results.make_row(row_name(o, cap), "rl", o, cap,
                             seeds, per_run[i * ns:(i + 1) * ns], env_steps_per_seed=steps)
            for i, (o, cap) in enumerate(zip(obs, caps))]
    prov = results.provenance({"env": env_cfg, "train": train_cfg, "eval": eval_cfg, "caps": caps,
                               "obs": obs},
                              time.time() - t_start, seeds=seeds)
    prov.update({"train_wall_s": round(train_wall, 2), "compile_s": compile_s,
                 "eval_wall_s": round(eval_wall, 2)})
    from .tune import example_episode
    traces = jax.tree_util.tree_map(np.asarray, traces)
    k = example_episode(traces["e"][0])
    examples = [jax.tree_util.tree_map(lambda x: x[i * ns, k], traces) for i in range(len(caps))]
    out = {"row": rows[0], "rows": rows, "history": history, "provenance": prov, "ts": ts,
           "compile_s": compile_s, "example": (k, examples[0]), "examples": (k, examples)}
    if table is not None:
        results.write_table(table, table_name, rows, eval_cfg, env_cfg.task.p_g, prov)
    if policy_path is not None:
        export_policy(policy_path, env_cfg, train_cfg, params, seeds, prov)
    from . import plots
    if curve_path is not None and history["env_steps"]:
        plots.learning_curve(history["env_steps"], np.asarray(history["reward_per_step"]),
                             np.asarray(history["eval_sr"]), curve_path,
                             f"RPO, {rl_row_name(env_cfg.task)}, {n_runs} run(s)")
    if timeseries_path is not None:
        plots.timeseries([(f"{rows[i]['name']}, seed {seeds[0]}", examples[i])
                          for i in range(len(caps))], env_cfg.task.dt, timeseries_path,
                         f"RL policy on evaluation episode {k}")
    log(results.format_table(rows))
    return out

"""The training loop: every run (variants x seeds) in one vmapped program, a monitoring
evaluation after each jitted call, a progress callback, checkpoints and exact resume.

In the Brax style, :func:`train` takes the env config, the training config, the runs and
a progress callback, and returns the trained state and the history; writing tables,
policy files and plots is the caller's job (experiments/train.py). The training maths
(networks, RPO loss, one iteration) is rpo.py's.
"""

from __future__ import annotations

import concurrent.futures
import dataclasses
import time
from pathlib import Path
from typing import Any, Callable, NamedTuple, Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np
from jax.sharding import Mesh, NamedSharding, PartitionSpec

from . import cap, checkpoint, faults, observation, program_cache, results, rpo, runlock
from .config import ConfigError, EnvConfig, EvalConfig, to_dict
from .constants import RL_V_MAX
from .env import BallBeamEnv
from .evaluate import make_evaluator, summarize


@dataclasses.dataclass(frozen=True)
class Variant:
    """One training condition, a table row: what the actor sees, the velocity cap, the
    e_goal curriculum. The critic always sees the whole vector (privileged)."""

    obs: str = "full"  # the actor's observation: a subset of observation.SUBSETS
    v_max: Optional[float] = RL_V_MAX  # None: no cap
    curriculum: Optional[tuple[tuple[float, float], ...]] = None  # ((progress, e_goal), ...)
    # "mlp"; "linear": clip(w . inputs + b); "pid": the incremental PID law with its three
    # gains as log parameters (an RL-tuned PID), started at ``pid_start`` (rpo.with_actor_heads)
    actor: str = "mlp"
    history: int = 0  # memory: the actor sees its last `history` observations (0: the current)
    tag: str = ""  # how it was trained, for the row's name (e.g. "noise-trained")
    pid_start: Optional[tuple[float, float, float]] = None  # (Kp, Ti, Td) the "pid" actor starts at

    @property
    def key(self) -> results.RowKey:
        """The row this run makes (its tag: how it was trained, and its memory)."""
        tags = [t for t in (self.tag, f"memory {self.history}" if self.history else "") if t]
        return results.RowKey.of("rl", self.obs, self.v_max, self.actor, ", ".join(tags))

    @property
    def name(self) -> str:
        return self.key.label


def rl_env_config(env_cfg: EnvConfig) -> EnvConfig:
    """The settings at the RL row's cap (Variant's default): the env the bench and the
    profile time Table I's program in."""
    return dataclasses.replace(env_cfg, task=dataclasses.replace(env_cfg.task, v_max=Variant().v_max))


def groups(variants: Sequence[Variant]) -> list[tuple[Variant, ...]]:
    """Variants that can share one program: the same curriculum (caps and observation
    masks are per-run data). Order of first appearance."""
    by_curriculum: dict = {}
    for v in variants:
        by_curriculum.setdefault(v.curriculum, []).append(v)
    return [tuple(vs) for vs in by_curriculum.values()]


def env_config(env_cfg: EnvConfig, variants: Sequence[Variant]) -> EnvConfig:
    """The env that ``variants`` (one group) train in: the actor layout of their subsets
    (observation.layout: their subset when they share one, else the whole vector with
    per-run masks); their cap when they share one (the policy file's default); with a
    curriculum, episodes start outside the goal."""
    if len({v.curriculum for v in variants}) != 1:
        raise ConfigError("variants with different curricula train in separate programs")
    try:
        layout = observation.layout(v.obs for v in variants)
    except KeyError as err:
        raise ConfigError(err.args[0]) from None
    caps = {v.v_max for v in variants}
    task = dataclasses.replace(env_cfg.task, obs=layout.name,
                               init_outside_goal=variants[0].curriculum is not None,
                               v_max=caps.pop() if len(caps) == 1 else env_cfg.task.v_max)
    return dataclasses.replace(env_cfg, task=task).validate()


class Runs(NamedTuple):
    """Per-run data of one program, run = variant-major, seed-minor."""

    variants: tuple[Variant, ...]
    seeds: list[int]
    keys: jnp.ndarray  # [runs, 2]
    caps: jnp.ndarray  # [runs] float32, inf = no cap
    masks: jnp.ndarray  # [runs, SIZE]: each run's subset's mask (observation.Subset.mask)
    actor: jnp.ndarray  # [runs] int32: the actor head, an index into the program's actors
    frames: jnp.ndarray  # [runs] int32: frames of the stack the actor is shown
    pid_start: jnp.ndarray  # [runs, 3] float32: log (Kp, Ti, Td) a "pid" actor starts at

    @property
    def n(self) -> int:
        return len(self.variants) * len(self.seeds)


def make_runs(env: BallBeamEnv, cfg: rpo.TrainConfig, variants: Sequence[Variant]) -> Runs:
    per_run = lambda f: [f(v) for v in variants for _ in cfg.seeds]
    caps = cap.limits(per_run(lambda v: v.v_max))
    masks = per_run(lambda v: observation.subset(v.obs).mask())
    starts = per_run(lambda v: np.log(v.pid_start) if v.pid_start else np.zeros(3))
    return Runs(tuple(variants), cfg.seeds, jnp.concatenate([rpo.seed_keys(cfg)] * len(variants)),
                jnp.asarray(caps, jnp.float32), jnp.asarray(np.stack(masks)),
                jnp.asarray(per_run(lambda v: cfg.actors.index(v.actor)), jnp.int32),
                jnp.asarray(per_run(lambda v: max(1, v.history)), jnp.int32),
                jnp.asarray(np.stack(starts), jnp.float32))


def actors(variants: Sequence[Variant]) -> tuple[str, ...]:
    """The actor heads a program needs, in rpo.ACTORS order (("mlp",) keeps the plain
    MLP policy, and its policy files, as they were)."""
    want = {v.actor for v in variants}
    if want - set(rpo.ACTORS):
        raise ConfigError(f"unknown actor(s) {sorted(want - set(rpo.ACTORS))}: choose from {rpo.ACTORS}")
    for v in variants:
        start = v.pid_start
        if (v.actor == "pid") != (start is not None) or (start is not None and not (
                len(start) == 3 and all(g > 0 and np.isfinite(g) for g in start))):
            raise ConfigError(f"{v.name}: the pid actor needs pid_start, three positive gains "
                              f"(Kp, Ti, Td), and no other actor takes one; got {start!r}")
    return tuple(a for a in rpo.ACTORS if a in want)


def shard_runs(tree, n_runs: int):
    """Spread the independent runs (the leading axis of every leaf) over all local devices
    with a 1-D mesh; jit then partitions the vmapped program with no communication. Every
    other array is replicated on the mesh. Applied to every call's output too: jit may
    place a leaf differently from its input (a run-axis leaf replicated), and a call whose
    inputs are placed differently compiles again. One device, or a run count the devices
    do not divide: left as is."""
    devices = jax.local_devices()
    if len(devices) < 2 or n_runs % len(devices):
        return tree
    mesh = Mesh(np.asarray(devices), ("runs",))
    split, same = NamedSharding(mesh, PartitionSpec("runs")), NamedSharding(mesh, PartitionSpec())
    return jax.tree_util.tree_map(
        lambda x: jax.device_put(x, split if x.ndim and x.shape[0] == n_runs else same)
        if isinstance(x, jax.Array) else x, tree)


HISTORY_KEYS = ("env_steps", "reward_per_step", "episode_return", "eval_sr", "eval_se_mm",
                "eval_cont_s", "failure_rate", "wall_s", "train_call_s", "eval_call_s"
                ) + rpo.DIAGNOSTICS


class TrainResult(NamedTuple):
    ts: Any  # the final TrainState, batched over runs
    history: dict  # per call: HISTORY_KEYS, per-run lists
    env: BallBeamEnv  # the env the runs trained in (env.cfg: what was trained)
    cfg: rpo.TrainConfig  # the training config as run (with the variants' curriculum)
    runs: Runs
    controller: Any  # the policy as a Controller (params: rpo.policy_params(ts))
    compile_s: Optional[float]  # the first call of this process, compile included
    train_wall_s: float
    stopped: bool  # ended early by stop_after_calls (a checkpoint holds the state)

    @property
    def params(self):
        return rpo.policy_params(self.ts)


@dataclasses.dataclass(frozen=True)
class Loop:
    """How the loop runs, not what it learns: where checkpoints go, when it stops."""

    run_dir: Optional[Path] = None  # checkpoints (None: none written)
    resume: bool = False  # continue from the newest checkpoint in run_dir
    stop_when_sr: Optional[float] = None  # end once every run's monitoring SR reaches it
    # ... and, where given, its monitoring SE (mm) and CONT (s) are at most these: a policy
    # that settles close and soon, not one at the edge of the success tolerance
    stop_se_mm: Optional[float] = None
    stop_cont_s: Optional[float] = None
    # end once every run has reached stop_when_sr or gone this many calls without raising
    # its best monitoring SR by PLATEAU_GAIN points (None: never for a plateau)
    plateau_calls: Optional[int] = None
    stop_after_calls: Optional[int] = None  # end after this many calls (an interruption)
    overlap_compile: Optional[bool] = None  # compile the monitor beside the first call
    # (default: on an accelerator; on 2 CPU cores the two compiles compete)


PLATEAU_GAIN = 2.0  # SR points a run's best monitoring SR must gain to count as progress


def finished(history: dict, loop: Loop) -> bool:
    """Whether every run is done by the loop's rules after the calls so far (``history``'s
    monitoring metrics: per call, per run): solved (monitoring SR >= stop_when_sr, SE <=
    stop_se_mm and CONT <= stop_cont_s where given), or, with plateau_calls = K, no gain of
    PLATEAU_GAIN SR points over its best of the calls before the last K."""
    if not history["eval_sr"] or (loop.stop_when_sr is None and loop.plateau_calls is None):
        return False
    sr = np.asarray(history["eval_sr"], np.float64)  # [calls, runs]
    solved = sr[-1] >= (np.inf if loop.stop_when_sr is None else loop.stop_when_sr)
    for key, bound in (("eval_se_mm", loop.stop_se_mm), ("eval_cont_s", loop.stop_cont_s)):
        if bound is not None:  # a history from before the key was kept: not solved yet
            last = (history.get(key) or [[np.inf] * sr.shape[1]])[-1]
            solved &= np.asarray(last, np.float64) <= bound
    k = loop.plateau_calls
    if k is None or len(sr) <= k:
        return bool(solved.all())
    stalled = sr[-k:].max(0) < sr[:-k].max(0) + PLATEAU_GAIN
    return bool((solved | stalled).all())


MONITOR_KEYS = ("SR", "SE_mm", "CONT_s")  # what the monitoring evaluation reports per run


def _monitor(env, controller, cfg: EvalConfig, caps, key: Any = None) -> Callable:
    """The monitoring evaluation on ``cfg``'s episodes: {metric: per run (Python floats)}
    for MONITOR_KEYS. ``key``: what built the controller (the configs), naming its program
    in the program cache."""
    n = caps.shape[0]
    run = program_cache.cached(make_evaluator(env, controller, cfg, batch_params=True),
                               "monitor", {"built_from": key, "eval": to_dict(cfg)},
                               files=(env.cfg.physics.mjcf_path,))
    v_max = jnp.asarray(caps, jnp.float32)

    def monitor(ts):
        per_ep, _ = run(rpo.policy_params(ts), v_max)
        runs = [summarize({k: v[s] for k, v in per_ep.items()}) for s in range(n)]
        return {k: [r[k] for r in runs] for k in MONITOR_KEYS}

    return monitor


def _start(tr: rpo.Trainer, runs: Runs, loop: Loop, meta: dict):
    """(first call, state, history): fresh, or restored from the newest checkpoint. A
    fresh start never overwrites a run directory's checkpoints."""
    if loop.resume and loop.run_dir is None:
        raise ConfigError("resume needs a run directory")
    if not loop.resume and loop.run_dir is not None and checkpoint.steps(loop.run_dir):
        raise ConfigError(f"{loop.run_dir} already holds checkpoints: pass --resume to "
                          "continue that run or --fresh to start over")
    v_init = jax.jit(jax.vmap(tr.init))
    args = (runs.keys, runs.caps, runs.masks, runs.actor, runs.frames, runs.pid_start)
    if not loop.resume:
        return 0, v_init(*args), {k: [] for k in HISTORY_KEYS}
    abstract = jax.eval_shape(v_init, *args)
    return checkpoint.restore(loop.run_dir, abstract, meta)


def _record(history: dict, ts, metrics, mon: dict, t_start: float, dt_call: float,
            dt_eval: float):
    last = {k: np.asarray(v)[:, -1] for k, v in metrics.items()}
    history["env_steps"].append(float(np.asarray(ts.env_steps)[0]))
    history["reward_per_step"].append(
        [float(x) for x in np.asarray(metrics["reward_per_step"]).mean(1)])
    history["episode_return"].append([float(x) for x in last["episode_return"]])
    history["failure_rate"].append([float(x) for x in last["failure_rate"]])
    for key in rpo.DIAGNOSTICS:  # the call's mean; absent from histories of older runs
        history.setdefault(key, []).append(
            [float(x) for x in np.asarray(metrics[key]).mean(1)])
    for key, name in (("eval_sr", "SR"), ("eval_se_mm", "SE_mm"), ("eval_cont_s", "CONT_s")):
        history.setdefault(key, []).append([float(x) for x in mon[name]])
    history["wall_s"].append(time.time() - t_start)
    history["train_call_s"].append(dt_call)  # the first call includes the compile
    history["eval_call_s"].append(dt_eval)  # the first includes the monitor's compile


def chunk_program(tr: rpo.Trainer, iterations: int):
    """jit(vmap over runs): ``iterations`` training iterations -> (state, metrics)."""
    return jax.jit(jax.vmap(lambda s: jax.lax.scan(lambda c, _: tr.iterate(c), s, None,
                                                   length=iterations)))


def train(env_cfg: EnvConfig, cfg: rpo.TrainConfig, variants: Sequence[Variant],
          monitor_cfg: EvalConfig, progress_fn: Optional[Callable] = None,
          loop: Loop = Loop()) -> TrainResult:
    """Train ``cfg.num_seeds`` seeds of every variant (one group, see :func:`groups`) as
    one vmapped program. After each jitted call of ``cfg.iterations_per_call`` iterations
    the policy is evaluated on ``monitor_cfg`` and ``progress_fn(call, metrics, sr,
    history)`` is called (metrics: per run and iteration); checkpoints every
    ``cfg.checkpoint_every`` calls and at the end. The caller holds the run directory
    (``with runlock.hold(loop.run_dir)``, so a second process on it is refused at once)
    for as long as its job works there, this training and what it writes after."""
    runlock.require(loop.run_dir)
    t_start = time.time()
    cfg = dataclasses.replace(cfg, curriculum=variants[0].curriculum, actors=actors(variants),
                              history=max(v.history for v in variants)).validate()
    env = BallBeamEnv(env_config(env_cfg, variants))
    tr = rpo.make_trainer(env, cfg)
    runs = make_runs(env, cfg, variants)
    meta = {"config": {"env": to_dict(env.cfg), "train": to_dict(cfg),
                       "variants": to_dict(list(variants))}, "seeds": runs.seeds}
    start, ts, history = _start(tr, runs, loop, meta)
    if finished(history, loop):
        start = cfg.num_calls  # resumed after the stop: nothing left to train
    ts = shard_runs(ts, runs.n)
    chunk = program_cache.cached(chunk_program(tr, cfg.iterations_per_call), "train_chunk",
                                 meta["config"], files=(env.cfg.physics.mjcf_path,))
    controller = rpo.make_policy_controller(env, tr.nets, cfg.obs_filter)
    monitor = _monitor(env, controller, monitor_cfg, runs.caps, key=meta["config"])
    overlap = (jax.default_backend() != "cpu") if loop.overlap_compile is None else loop.overlap_compile
    # The monitor compiles (and runs once, result unused) in a second thread while the
    # first training call compiles: XLA compiles without the GIL, so the first call can
    # cost about the larger compile, not the sum.
    warm = (concurrent.futures.ThreadPoolExecutor(1).submit(monitor, ts)
            if overlap and start < cfg.num_calls else None)
    compile_s, t_loop, stopped = None, time.time(), False
    for call in range(start, cfg.num_calls):
        t0 = time.time()
        ts, metrics = jax.block_until_ready(chunk(ts))
        ts = shard_runs(ts, runs.n)  # back to the placements the call was compiled for
        faults.point("train_call")
        dt_call, t1 = time.time() - t0, time.time()
        compile_s = dt_call if compile_s is None else compile_s
        if warm is not None:
            warm.result()  # re-raises what the warm-up raised
            warm = None
        mon = monitor(ts)  # Python floats: blocks until the evaluation is done
        _record(history, ts, metrics, mon, t_start, dt_call, time.time() - t1)
        if progress_fn is not None:
            progress_fn(call + 1, metrics, mon["SR"], history)
        solved = finished(history, loop)
        last = call + 1 == cfg.num_calls or solved
        stopped = (loop.stop_after_calls is not None and not last
                   and call + 1 - start >= loop.stop_after_calls)
        if loop.run_dir is not None and (last or stopped or (call + 1) % cfg.checkpoint_every == 0):
            checkpoint.save(loop.run_dir, call + 1, ts, history, meta)
        if solved or stopped:
            break
    return TrainResult(ts, history, env, cfg, runs, controller, compile_s,
                       time.time() - t_loop, stopped)

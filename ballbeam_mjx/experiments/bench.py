"""``make bench``: throughput, compile time, time to solve, evaluation time, peak memory.

Writes one file per device, experiments/results/bench_<device>.json, with every measured
phase under ``phases`` (``--tag`` names it; top-level keys of a phase fixed by the issue,
rows per batch size beside them), and prints a short table. Timings are medians of repeated
calls after warm-up; compile time is reported separately.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
import re
import time
from pathlib import Path
from typing import Optional, Sequence

import jax
import jax.numpy as jnp
import numpy as np

from .. import program_cache, results, rpo, runlock, training
from ..config import ConfigError, EnvConfig, EvalConfig, shown
from ..control import pid
from ..env import BallBeamEnv
from ..evaluate import evaluate
from .train import clear_run, train_and_evaluate


SOLVE_SEEDS = (1, 5)  # time to solve: one seed, then this many vmapped seeds
SOLVED_SR = 100.0  # the monitoring SR (%) that counts as solved


def median_time(fn, *args, repeats: int = 3) -> float:
    """The median wall time of ``repeats`` calls of ``fn(*args)``, each waited for."""
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t0)
    return float(np.median(times))


ROLLOUT_STEPS = 60  # high-level steps per call of the throughput program


def rollout_program(env: BallBeamEnv, steps: int = ROLLOUT_STEPS):
    """The throughput program: ``steps`` vmapped high-level steps with zero action."""
    v_step = jax.vmap(env.step)

    def run(state):
        def body(s, _):
            return v_step(s, jnp.zeros(s.t.shape, jnp.float32)), None
        return jax.lax.scan(body, state, None, length=steps)[0]
    return jax.jit(run)


def reset_batch(env: BallBeamEnv, n: int):
    """``n`` fresh initial states from PRNGKey(0)."""
    return jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.PRNGKey(0), n))


def env_throughput(env: BallBeamEnv, sizes, steps: int = ROLLOUT_STEPS, log=print) -> list[dict]:
    """High-level steps/s (each = 3 controller steps + physics) for each batch size."""
    rows = []
    run = rollout_program(env, steps)
    for n in sizes:
        try:
            state = reset_batch(env, n)
            t0 = time.perf_counter()
            state = jax.block_until_ready(run(state))
            first = time.perf_counter() - t0
            t = median_time(run, state)
        except Exception as err:  # out of memory: stop growing
            log(f"  env batch {n}: failed ({type(err).__name__}); stopping here")
            break
        rows.append({"num_envs": n, "steps_per_s": n * steps / t, "call_s": t,
                     "first_call_s": first})
        log(f"  env batch {n:>8}: {n * steps / t:>14,.0f} high-level steps/s")
    return rows


GYM_SIZES = (1, 64, 1024)  # the Gymnasium vector env's batch sizes (docs/gymnasium.md)


def gym_throughput(env_cfg: EnvConfig, sizes=GYM_SIZES, steps: int = 60, scan: bool = True,
                   log=print) -> list[dict]:
    """The Gymnasium vector env's env steps/s (one ``step`` call per step, zero actions,
    its outputs copied to numpy as a trainer gets them) beside the JAX env's at the same
    N: ``jax_step_steps_per_s`` the jitted vmapped ``env.step`` called once per step (the
    same dispatch, nothing copied to the host) and, with ``scan``, ``jax_scan_steps_per_s``
    the bench's own program (``steps`` steps in one call, env_throughput). ``overhead``:
    the JAX step's rate over the adapter's."""
    from .. import gym_env  # lazy: gymnasium only for this phase
    s = gym_env.settings(env_config=env_cfg)
    env = gym_env.core(s).env
    v_step = jax.jit(jax.vmap(env.step))
    rows = []
    for n in sizes:
        venv = gym_env.BallBeamVectorEnv(num_envs=n, env_config=env_cfg)
        venv.reset(seed=0)
        zeros = np.zeros((n, 1), np.float32)
        venv.step(zeros)  # compile

        def gym_steps():
            for _ in range(steps):
                obs = venv.step(zeros)[0]
            return obs
        t_gym = median_time(gym_steps)
        state = reset_batch(env, n)
        a = jnp.zeros((n,), jnp.float32)
        state = jax.block_until_ready(v_step(state, a))

        def jax_steps(st):
            for _ in range(steps):
                st = v_step(st, a)
            return st
        row = {"num_envs": n, "gym_steps_per_s": n * steps / t_gym,
               "jax_step_steps_per_s": n * steps / median_time(jax_steps, state)}
        if scan:
            row["jax_scan_steps_per_s"] = env_throughput(env, [n], steps, log=lambda *_: None)[0]["steps_per_s"]
        row["overhead"] = row["jax_step_steps_per_s"] / row["gym_steps_per_s"]
        rows.append(row)
        log(f"  gym batch {n:>6}: {row['gym_steps_per_s']:>10,.0f} env steps/s; JAX step "
            f"{row['jax_step_steps_per_s']:>10,.0f}/s (x{row['overhead']:.2f})"
            + (f", JAX scan {row['jax_scan_steps_per_s']:>10,.0f}/s" if scan else ""))
    return rows


def run_gym(env_cfg: EnvConfig = EnvConfig(), sizes=GYM_SIZES, out_dir: Path = results.RESULTS_DIR,
            tag: str = "gym", steps: int = 60, scan: bool = True, log=print) -> dict:
    """The Gymnasium adapter's phase alone (``bench --gym``): ``gym_rows`` into
    ``phases[tag]`` of the device's bench file."""
    t0 = time.time()
    log("Gymnasium vector env throughput (beside the JAX env's)")
    rows = gym_throughput(env_cfg, sizes, steps, scan, log)
    config = {"env": env_cfg, "sizes": list(sizes), "steps": steps, "scan": scan}
    doc = {"complete": True, "gym_rows": rows,
           "provenance": results.provenance(config, time.time() - t0, seeds=[0])}
    path = bench_path(out_dir)
    write_phase(path, tag, doc)
    log(f"wrote {shown(path)} (phase {tag!r})")
    return doc


def peak_memory() -> Optional[int]:
    try:
        stats = jax.devices()[0].memory_stats()
        return int(stats["peak_bytes_in_use"]) if stats else None
    except Exception:
        return None


# The flags that tell vector units, and so CPU generations, apart: a virtual machine's model
# name is often only "AMD EPYC", while avx512_vp2intersect, say, is there from Zen 5 on.
VECTOR_UNITS = ("sse4_2", "avx", "avx2", "fma", "avx_vnni", "avx512f", "avx512bw", "avx512vl",
                "avx512_vnni", "avx512_bf16", "avx512_vp2intersect", "amx_tile")


def machine() -> dict:
    """The CPU a bench file was measured on: its model and the vector units its flags name
    (Linux /proc/cpuinfo; empty elsewhere) and its clock as the kernel reports it, so two
    machines' files can be compared."""
    info = {"cpu_model": None, "vector_units": [], "cpu_count": os.cpu_count(), "cpu_mhz": None}
    try:
        text = Path("/proc/cpuinfo").read_text()
    except OSError:
        return info
    for line in text.splitlines():
        key, _, value = line.partition(":")
        if key.strip() == "model name" and info["cpu_model"] is None:
            info["cpu_model"] = value.strip()
        if key.strip() == "cpu MHz" and info["cpu_mhz"] is None:
            with contextlib.suppress(ValueError):
                info["cpu_mhz"] = float(value)
        if key.strip() == "flags":
            flags = set(value.split())
            info["vector_units"] = [u for u in VECTOR_UNITS if u in flags]
            break
    return info


def _training_call(rl_env: BallBeamEnv, cfg: rpo.TrainConfig):
    """(``cfg``'s training call compiled, its state after the first call, that call's s)."""
    tr = rpo.make_trainer(rl_env, cfg)
    ts = jax.jit(tr.init)(jax.random.PRNGKey(0))
    chunk = jax.jit(lambda s: jax.lax.scan(lambda c, _: tr.iterate(c), s, None,
                                           length=cfg.iterations_per_call)[0])
    t0 = time.perf_counter()
    ts = jax.block_until_ready(chunk(ts))
    return chunk, ts, time.perf_counter() - t0


def _call_time(rl_env: BallBeamEnv, cfg: rpo.TrainConfig) -> tuple[float, float]:
    """(median s per training call, first call s) of ``cfg``'s training program."""
    chunk, ts, first = _training_call(rl_env, cfg)
    return median_time(chunk, ts, repeats=2), first


def train_call_shares(rl_env: BallBeamEnv, train_cfg: rpo.TrainConfig, log=print):
    """(training env steps/s, compile s, the call's shares): the shares from the same call
    with one epoch of one minibatch (its SGD cut to one gradient step): ``update`` = 1 -
    that call's time / the full call's, ``rollout`` the rest (an upper bound: it keeps one
    gradient step)."""
    t_call, first = _call_time(rl_env, train_cfg)
    rate = train_cfg.iterations_per_call * train_cfg.steps_per_iteration / t_call
    t_one, _ = _call_time(rl_env, dataclasses.replace(train_cfg, num_epochs=1, num_minibatches=1))
    shares = {"call_s": t_call, "one_minibatch_call_s": t_one,
              "rollout": min(1.0, t_one / t_call), "update": max(0.0, 1.0 - t_one / t_call)}
    log(f"  {rate:,.0f} env steps/s while training ({train_cfg.num_envs} envs); "
        f"compile {first - t_call:.1f} s; update {100 * shares['update']:.0f}% of a call")
    return rate, first - t_call, shares


PAIRS = 5  # alternating (raw env call, training call) pairs of the paired ratio


def paired_ratio(env: BallBeamEnv, rl_env: BallBeamEnv, train_cfg: rpo.TrainConfig,
                 pairs: int = PAIRS, log=print) -> dict:
    """Training's env steps/s over the env's own at the training's batch, from ``pairs``
    alternating calls of the two programs: the median of the per-pair ratios and each
    pair's. Why paired: on shared cores a machine's speed drifts by up to a third between
    runs (PERF.md), and the ratio of two medians timed minutes apart takes the drift
    whole; calls seconds apart share it."""
    n = train_cfg.num_envs
    run, state = rollout_program(env), reset_batch(env, n)
    jax.block_until_ready(run(state))
    chunk, ts, _ = _training_call(rl_env, train_cfg)
    steps = train_cfg.iterations_per_call * train_cfg.steps_per_iteration
    ratios = []
    for _ in range(pairs):
        raw = n * ROLLOUT_STEPS / median_time(run, state, repeats=1)
        ratios.append((steps / median_time(chunk, ts, repeats=1)) / raw)
    out = {"num_envs": n, "median": float(np.median(ratios)), "ratios": ratios}
    log(f"  training / raw env at {n} envs: {100 * out['median']:.0f}% (median of {pairs} pairs, "
        f"{100 * min(ratios):.0f}-{100 * max(ratios):.0f}%)")
    return out


def _throughput(env_cfg: EnvConfig, rl_env: BallBeamEnv, sizes, train_cfg: rpo.TrainConfig, log):
    """(env rows, training env steps/s, training compile s, the call's shares)."""
    log("environment throughput")
    env_rows = env_throughput(BallBeamEnv(env_cfg), sizes, log=log)
    log("training throughput")
    rate, compile_s, shares = train_call_shares(rl_env, train_cfg, log)
    shares["train_to_raw"] = paired_ratio(BallBeamEnv(env_cfg), rl_env, train_cfg, log=log)
    return env_rows, rate, compile_s, shares


def eval_time(env_cfg: EnvConfig, eval_cfg: EvalConfig, log):
    """(median s, first call s) of the evaluation protocol with a PID."""
    log("evaluation time (1000 episodes x 10 s, PID)")
    pid_env = BallBeamEnv(dataclasses.replace(env_cfg, task=dataclasses.replace(
        env_cfg.task, obs="pid")))
    gains = pid.PIDGains.make(8.0, 1.0, 1.0)
    ctrl = pid.make_controller(pid_env.cfg.task.dt)
    t0 = time.perf_counter()
    jax.block_until_ready(evaluate(pid_env, ctrl, gains, eval_cfg))
    first = time.perf_counter() - t0
    # Median of 3 calls on an accelerator; one on the CPU, where a call takes 20-40 s.
    t = median_time(evaluate, pid_env, ctrl, gains, eval_cfg,
                     repeats=1 if jax.default_backend() == "cpu" else 3)
    log(f"  {t:.2f} s (first call with compile {first:.1f} s)")
    return t, first


def load_average() -> Optional[float]:
    """The 1-minute load average (None where the OS has none): timings on shared cores."""
    try:
        return round(os.getloadavg()[0], 2)
    except (AttributeError, OSError):
        return None


def cache_files() -> dict:
    """How many files the compilation and program caches hold (None: the cache is off)."""
    count = lambda d: (sum(1 for p in Path(d).rglob("*") if p.is_file())
                       if d and Path(d).is_dir() else (0 if d else None))
    return {"jax": count(os.environ.get("JAX_COMPILATION_CACHE_DIR")),
            "programs": count(os.environ.get(program_cache.ENV_VAR))}


def time_to_solve(env_cfg: EnvConfig, cfg: rpo.TrainConfig, eval_cfg: EvalConfig,
                  overlap_compile: Optional[bool], log,
                  stop_sr: Optional[float] = SOLVED_SR) -> dict:
    """Train the Table I variant until every seed's monitoring SR (``cfg.eval_episodes``
    episodes) reaches ``stop_sr``, or (None: ``make train``'s job) its whole budget. The
    clock stops at the end of the last training call's evaluation (the loop's wall_s,
    compile included), where the monitor must say SOLVED_SR; the final evaluation on
    ``eval_cfg`` after it is ``after_solve_s``, its row ``final_sr`` / ``final_se_mm`` /
    ``final_cont_s`` (``make train``'s printed result), and the whole job
    ``with_final_eval_s``."""
    t0, load_start, caches = time.time(), load_average(), cache_files()
    loop = training.Loop(run_dir=Path("runs") / f"bench_solve_{cfg.num_seeds}",
                         stop_when_sr=stop_sr, overlap_compile=overlap_compile)
    with runlock.hold(loop.run_dir):
        clear_run(loop.run_dir)
        out = train_and_evaluate(env_cfg, cfg, [training.Variant("full")], eval_cfg,
                                 loop, log=log)
    wall_all, hist = time.time() - t0, out.history
    solved = bool(hist["eval_sr"]) and min(hist["eval_sr"][-1]) >= (stop_sr or SOLVED_SR)
    wall = hist["wall_s"][-1] if solved else None
    tr_s, ev_s = hist["train_call_s"], hist["eval_call_s"]
    row = out.rows[0] if out.rows else None
    final = lambda k: row[k]["mean"] if row else None
    d = {"wall_s": wall, "solved": solved, "seeds": cfg.seeds, "compile_s": out.compile_s,
         "wall_without_compile_s": (wall - out.compile_s) if solved else None,
         "calls": len(tr_s), "training_s": sum(tr_s[1:]), "evaluations_s": sum(ev_s),
         "eval_call_median_s": float(np.median(ev_s[1:] or ev_s)),
         "other_s": (wall - sum(tr_s) - sum(ev_s)) if solved else None,
         "after_solve_s": (wall_all - wall) if solved else None,
         "train_call_s": tr_s, "eval_call_s": ev_s,
         "env_steps_per_seed": hist["env_steps"][-1] if hist["env_steps"] else 0,
         "eval_sr_last": hist["eval_sr"][-1] if hist["eval_sr"] else None,
         "stop_sr": stop_sr, "monitor_episodes": cfg.eval_episodes,
         "best_eval_sr": max((min(sr) for sr in hist["eval_sr"]), default=None),
         "final_sr": final("SR"), "final_se_mm": final("SE_mm"),
         "final_cont_s": final("CONT_s"),
         "final_episodes": eval_cfg.episodes, "with_final_eval_s": wall_all,
         "load_avg_1min": [load_start, load_average()],  # at start and end: others share the CPU
         "cache_files_at_start": caches}  # cold (empty) or warm
    log(f"  solved={solved} in {wall if solved else wall_all:.1f} s (compile "
        f"{d['compile_s']:.1f} s, training {d['training_s']:.1f} s, {d['calls']} "
        f"evaluations {d['evaluations_s']:.1f} s; final evaluation and files after it "
        f"{d['after_solve_s'] or 0.0:.1f} s; final row on {eval_cfg.episodes} episodes: SR "
        f"{d['final_sr']}%, SE {d['final_se_mm']} mm, CONT {d['final_cont_s']} s)")
    return d


def bench_path(out_dir: Path) -> Path:
    """The device's bench file: one per device, every measured phase in it."""
    return Path(out_dir) / f"bench_{results.device_slug()}.json"


def write_phase(path: Path, tag: str, doc: dict) -> dict:
    """Merge one phase's document into the device's bench file under ``phases[tag]``."""
    try:
        whole = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError):
        whole = {}
    phases = dict(whole.get("phases", {}), **{tag: doc})
    whole = {"device": results.device_name(), "phases": dict(sorted(phases.items()))}
    results.atomic_write_json(path, whole)
    return whole


def run(sizes, train_cfg: rpo.TrainConfig, solve_cfg: Optional[rpo.TrainConfig],
        eval_cfg: EvalConfig = EvalConfig(), env_cfg: EnvConfig = EnvConfig(),
        out_dir: Path = results.RESULTS_DIR, tag: str = "", solve_only: bool = False,
        eval_only: bool = False, overlap_compile: Optional[bool] = None,
        solve_seeds: tuple[int, ...] = SOLVE_SEEDS, stop_sr: Optional[float] = SOLVED_SR, log=print) -> dict:
    """All phases in order into ``phases[tag or "default"]`` of the device's bench file;
    ``solve_only`` runs just the time-to-solve phase (the other fields stay null), for a
    short GPU slot; ``eval_only`` just the evaluation timing (to compare XLA flags, say).
    ``overlap_compile`` goes to the training loop (None: on for an accelerator);
    ``solve_seeds``: the seed counts of the time-to-solve runs, each stopping at ``stop_sr``
    (None: each trains its whole budget)."""
    if solve_only and eval_only:
        raise ConfigError("choose at most one of --solve-only and --eval-only")
    t_start = time.time()
    rl_env = BallBeamEnv(training.rl_env_config(env_cfg))
    m = dict(env_rows=[], train_rate=None, compile_s=None, eval_s=None, eval_first=None,
             shares=None)
    if not (solve_only or eval_only):
        m["env_rows"], m["train_rate"], m["compile_s"], m["shares"] = _throughput(
            env_cfg, rl_env, sizes, train_cfg, log)
    if not solve_only:
        m["eval_s"], m["eval_first"] = eval_time(env_cfg, eval_cfg, log)
    solve_cfg = None if eval_only else solve_cfg
    path, tag = bench_path(out_dir), tag or "default"
    # The throughput phases use PRNGKey(0); the time-to-solve runs use the solve config's seeds.
    seeds = list(dict.fromkeys(([] if solve_only or eval_only else [0]) + (
        [] if solve_cfg is None else dataclasses.replace(solve_cfg, num_seeds=max(solve_seeds)).seeds)))
    config = {"env": env_cfg, "train": train_cfg, "solve": solve_cfg, "eval": eval_cfg,
              "sizes": list(sizes), "solve_only": solve_only, "eval_only": eval_only,
              "overlap_compile": overlap_compile, "solve_seeds": list(solve_seeds),
              "stop_sr": stop_sr}
    solve: dict = {}

    def write(complete: bool) -> dict:
        """Written after every phase, so a run cut off by a time limit keeps what it measured."""
        prov = results.provenance(config, time.time() - t_start, seeds=seeds)
        return write_phase(path, tag, _document(m, solve, train_cfg, complete, prov))["phases"][tag]

    write(complete=False)
    for n in (solve_seeds if solve_cfg is not None else ()):
        log(f"time to solve, {n} seed(s)")
        solve[n] = time_to_solve(rl_env.cfg, dataclasses.replace(solve_cfg, num_seeds=n),
                                 eval_cfg, overlap_compile, log, stop_sr)
        write(complete=False)
    doc = write(complete=True)
    log(f"wrote {shown(path)} (phase {tag!r})")
    _summary(doc, {n: k for n, k in ((1, "time_to_solve_s"), (5, "time_to_solve_5_seeds_s"))
                   if n in solve}, log)
    return doc


def _document(m: dict, solve: dict, train_cfg: rpo.TrainConfig, complete: bool, prov: dict) -> dict:
    best = max(m["env_rows"], key=lambda r: r["steps_per_s"]) if m["env_rows"] else None
    return {
        "complete": complete,
        "env_steps_per_s": best["steps_per_s"] if best else None,
        "env_steps_per_s_num_envs": best["num_envs"] if best else None,
        "env_rows": m["env_rows"],
        "train_env_steps_per_s": m["train_rate"],
        "train_num_envs": train_cfg.num_envs,
        "train_call_shares": m.get("shares"),
        "compile_s": m["compile_s"],
        "time_to_solve_s": solve.get(1, {}).get("wall_s"),
        "time_to_solve_5_seeds_s": solve.get(5, {}).get("wall_s"),
        "time_to_solve_detail": solve,
        "eval_s": m["eval_s"],
        "eval_first_call_s": m["eval_first"],
        "peak_memory_bytes": peak_memory(),
        "machine": machine(),
        "provenance": prov,
    }


def _summary(doc: dict, measured: dict, log) -> None:
    """``measured``: the time-to-solve keys whose runs ran (a None there: not solved)."""
    for k, fmt in (("env_steps_per_s", ",.0f"), ("train_env_steps_per_s", ",.0f"),
                   ("compile_s", ".1f"), ("eval_s", ".2f"), ("time_to_solve_s", ".1f"),
                   ("time_to_solve_5_seeds_s", ".1f")):
        v = doc[k]
        missing = "not solved" if k in measured.values() else "-"
        log(f"{k:<28}{(format(v, fmt) if v is not None else missing):>16}")


def card(device: Optional[str]) -> str:
    """A recorded device as the tables name it: 'gpu:NVIDIA H100 80GB HBM3 x1' -> 'H100',
    the CPU as 'CPU', none as '-'."""
    if not device:
        return "-"
    found = re.search(r"\b([A-Z]\d{2,4})\b", device)
    return found.group(1) if found else ("CPU" if "cpu" in device else device)


def _limits(prov: dict) -> str:
    """'4/4', '1/1u' (unrolled; None, the default, unrolls on an accelerator), '1/1us' (and
    MJX's Cholesky as straight-line code, results.linalg_as_run)."""
    physics = prov["config"]["env"]["physics"]
    unroll = physics.get("unroll_substeps")
    unroll = (results.recorded_backend(prov) != "cpu") if unroll is None else unroll
    return (f"{physics['solver_iterations']}/{physics['ls_iterations']}" + ("u" if unroll else "")
            + ("s" if results.linalg_as_run(prov) else ""))


def _caches(files: Optional[dict]) -> str:
    """'0 / 0' (cold), '555 / 2' (warm), 'off' for a cache not set, '-' before the record."""
    if files is None:
        return "-"
    show = lambda n: "off" if n is None else str(n)
    return f"{show(files.get('jax'))} / {show(files.get('programs'))}"


def _xla_flags(xla_flags: Optional[str]) -> str:
    """The XLA options a solve run was measured under that change its time: GPU command
    buffers and the autotuning level (the rest of XLA_FLAGS is in the provenance)."""
    flags = xla_flags or ""
    shown = []
    buffers = re.search(r"--xla_gpu_enable_command_buffer=(\S*)", flags)
    if buffers:
        shown.append(f"command buffers {buffers.group(1) or 'off'}")
    autotune = re.search(r"--xla_gpu_autotune_level=(\d+)", flags)
    if autotune:
        shown.append(f"autotune level {autotune.group(1)}")
    return ", ".join(shown) or "XLA's defaults"


def solve_table_md(bench_docs: Sequence[dict]) -> str:
    """Every time-to-solve run of the bench files as PERF.md's table: per phase and seed
    count, the card, the solver limits, the evaluator's compile (beside the first training
    call or after it), the XLA options that change its speed, the time to solve, the
    calls, and where the time went (first call: training + evaluation, compiles included;
    then the means per later call; the rest; the final evaluation and files after the
    solve), and how many files the compilation and program caches held at the start
    (empty: a cold run)."""
    lines = ["| phase (in the card's bench file) | card | solver limits | evaluator compile "
             "| XLA options | cache files at start (XLA / programs) | seeds | time to solve "
             "| calls | first call (train + eval) | train per call | eval per call | other "
             "| after solve |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    mean = lambda xs: sum(xs) / len(xs) if xs else 0.0
    for doc in bench_docs:
        for tag, phase in doc["phases"].items():
            prov, runs = phase["provenance"], phase.get("time_to_solve_detail") or {}
            cfg = prov["config"]
            # No key: a run from before the option, which compiled the evaluator after the
            # first call; None: the default, beside it on an accelerator.
            overlap = cfg.get("overlap_compile", False)
            compile_mode = "serial" if overlap is False else "overlapped"
            for n, d in runs.items():
                if not d.get("solved"):
                    continue
                tr, ev = d["train_call_s"], d["eval_call_s"]
                lines.append(
                    f"| `{tag}` | {card(doc['device'])} | {_limits(prov)} | "
                    f"{compile_mode} | {_xla_flags(prov.get('xla_flags'))} | "
                    f"{_caches(d.get('cache_files_at_start'))} | {n} | "
                    f"**{d['wall_s']:.1f} s** | {d['calls']} | {tr[0]:.1f} + {ev[0]:.1f} s | "
                    f"{mean(tr[1:]):.2f} s | {mean(ev[1:]):.2f} s | {d['other_s']:.1f} s | "
                    f"{d['after_solve_s']:.1f} s |")
    return "\n".join(lines)

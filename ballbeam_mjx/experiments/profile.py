"""``make bench-gpu ARGS=--profile``: where a high-level step's time goes, per solver limit
(:func:`run_profile`: a phase of the device's bench file, experiments/bench.py).

Why: the evaluation is latency-bound (600 sequential high-level steps, each 3 SE(3)
controller steps + 3 ``mjx.step``) and training throughput saturates at large batch, so
the two questions are how many kernels one step launches (latency) and how long the device
is busy per step (throughput). For each solver limit (iterations / line-search iterations)
this measures, on the environment rollout that the bench's throughput rows time:

- the compiled program's size: fusions, ``while`` loops, custom calls (library kernels);
- a device trace (``jax.profiler``, read back with ``ProfileData``): kernels launched and
  device-busy time per high-level step, the busy fraction of the traced wall time (the rest
  is launch gaps and host round trips of ``while`` conditions), the costliest kernels;
- wall time per high-level step at a small batch (latency) and at a large one (throughput);
- the 1000-episode evaluation (PID) and one training call of Table I's program with and
  without its SGD (rollout vs update share);
- the high-level step taken apart at the large batch (:func:`component_profile`): the same
  ``STEPS`` as separate programs of the MuJoCo steps alone, the SE(3) controller alone, the
  policy network alone and an empty scan, so the device time of a step divides into the
  constraint solver's physics, the controller, the policy and the loop's overhead.

The solver's outer loop is a ``while_loop`` (converged or ``iterations``), except at one
iteration, where MJX applies the Newton step once without a loop; the line search is a
fixed-length ``scan`` of ``ls_iterations``.
"""

from __future__ import annotations

import collections
import dataclasses
import glob
import re
import tempfile
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from .. import observation, results, rpo, training
from ..config import EnvConfig, EvalConfig, shown
from ..control import geometric
from ..env import BallBeamEnv, physics_step
from . import bench
from .physics_setting import Setting

# The settings compared (physics_setting.py: solver limits, unrolled, straight-line Cholesky).
SOLVER_LIMITS = tuple(Setting(*s) for s in ((4, 4, False), (2, 2, False), (1, 1, False),
                                            (1, 1, True), (1, 1, True, True)))
STEPS = 60  # high-level steps per traced rollout (1 s)
COMPONENT_ENVS = 65536  # the batch the step is taken apart at: about where the card saturates


def with_solver_limits(env_cfg: EnvConfig, limits: Setting) -> EnvConfig:
    return dataclasses.replace(env_cfg, physics=limits.edit(env_cfg.physics))


def hlo_counts(compiled_text: str) -> dict:
    """Kernel-sized pieces of an optimised HLO module (each fusion is one kernel)."""
    return {"fusions": len(re.findall(r"\sfusion\(", compiled_text)),
            "while_loops": len(re.findall(r"\swhile\(", compiled_text)),
            "custom_calls": len(re.findall(r"\scustom-call\(", compiled_text))}


def trace_summary(fn, args, top: int = 8) -> dict:
    """Run ``fn(*args)`` once under the profiler; device kernels and busy time."""
    with tempfile.TemporaryDirectory() as d:
        with jax.profiler.trace(d):
            t0 = time.perf_counter()
            jax.block_until_ready(fn(*args))
            wall = time.perf_counter() - t0
        files = glob.glob(f"{d}/**/*.xplane.pb", recursive=True)
        if not files:
            return {"wall_s": wall, "kernels": None}
        data = jax.profiler.ProfileData.from_file(files[-1])
        per_name, spans = collections.defaultdict(lambda: [0, 0.0]), []
        for plane in data.planes:
            if not plane.name.startswith("/device:GPU"):
                continue
            for line in plane.lines:
                if not line.name.startswith("Stream"):
                    continue
                for ev in line.events:
                    per_name[ev.name][0] += 1
                    per_name[ev.name][1] += ev.duration_ns * 1e-9
                    spans.append((ev.start_ns, ev.start_ns + ev.duration_ns))
    if not spans:
        return {"wall_s": wall, "kernels": None}
    busy = sum(v[1] for v in per_name.values())
    ranked = sorted(per_name.items(), key=lambda kv: -kv[1][1])[:top]
    return {"wall_s": wall, "kernels": sum(v[0] for v in per_name.values()),
            "distinct_kernels": len(per_name), "busy_s": busy,
            "span_s": (max(e for _, e in spans) - min(s for s, _ in spans)) * 1e-9,
            "top": [{"name": n[:80], "count": c, "s": s} for n, (c, s) in ranked]}


def rollout_profile(env_cfg: EnvConfig, limits, sizes, log) -> dict:
    env = BallBeamEnv(with_solver_limits(env_cfg, limits))
    run = bench.rollout_program(env, STEPS)
    out = {"solver_limits": limits.as_list(), "sizes": {}}
    for n in sizes:
        state = bench.reset_batch(env, n)
        compiled = run.lower(state).compile()
        state = jax.block_until_ready(compiled(state))
        t = bench.median_time(compiled, state)
        tr = trace_summary(compiled, (state,))
        per_step = {k: tr[k] / STEPS for k in ("kernels", "busy_s") if tr.get(k) is not None}
        row = {"num_envs": n, "step_s": t / STEPS, "steps_per_s": n * STEPS / t,
               "hlo": hlo_counts(compiled.as_text()), "trace": tr,
               "kernels_per_step": per_step.get("kernels"),
               "busy_per_step_s": per_step.get("busy_s"),
               "busy_fraction": (tr["busy_s"] / tr["span_s"]) if tr.get("span_s") else None}
        out["sizes"][str(n)] = row
        log(f"  solver limits {limits.name}, {n:>7} envs: {t / STEPS * 1e6:8.1f} us/step, "
            f"{n * STEPS / t:>12,.0f} steps/s, kernels/step {row['kernels_per_step']}, "
            f"busy {row['busy_fraction']}")
    return out


def _component_programs(env: BallBeamEnv, cfg: rpo.TrainConfig) -> dict:
    """jit(batch -> batch) programs of ``STEPS`` high-level steps' worth of one piece each:
    the MuJoCo steps (n_low x n_sub per step, the rotors held at hover), the SE(3)
    controller (n_low calls per step on a fixed state), the policy network (one forward
    pass and sample per step) and an empty scan (the loop alone)."""
    n_phys = env.n_low * env.n_sub
    mj_step = physics_step(env.cfg.physics)
    i = env.idx
    nets = rpo.make_networks(env, cfg)
    params = nets.policy_network.init(jax.random.PRNGKey(0))
    normalizer = rpo.running_statistics.init_state(
        {"state": rpo.specs.Array((env.obs_size,), jnp.dtype("float32")),
         "privileged_state": rpo.specs.Array((observation.SIZE,), jnp.dtype("float32"))})

    def physics(s):
        def body(d, _):
            return jax.vmap(mj_step, in_axes=(None, 0))(env.model, d), None
        return s.replace(data=jax.lax.scan(body, s.data, None, length=STEPS * n_phys)[0])

    def controller(s):
        d = s.data
        q, qd = d.qpos[:, i.drone_qpos:i.drone_qpos + 3], d.qvel[:, i.drone_dof:i.drone_dof + 6]
        rot = d.xmat[:, i.drone_body]
        ctrl = jax.vmap(geometric.control, in_axes=(None, 0, 0, 0, 0, 0, None, 0))

        def body(g, _):
            return ctrl(env.geo, g, q, qd[:, :3], rot, qd[:, 3:], env.tip_xy, s.v_cmd)[1], None
        return s.replace(geo=jax.lax.scan(body, s.geo, None, length=STEPS * env.n_low)[0])

    def policy(s):
        def body(c, k):
            obs = {"state": s.obs + c[:, None], "privileged_state": s.full_obs}
            logits = nets.policy_network.apply(normalizer, params, obs)
            raw = nets.parametric_action_distribution.sample_no_postprocessing(logits, k)
            return c + raw[:, 0] * 1e-6, None
        keys = jax.random.split(jax.random.PRNGKey(1), STEPS)
        return s.replace(v_cmd=jax.lax.scan(body, s.v_cmd, keys)[0])

    def loop(s):
        return s.replace(v_cmd=jax.lax.scan(lambda c, _: (c + 1.0, None), s.v_cmd, None,
                                            length=STEPS)[0])

    return {name: jax.jit(fn) for name, fn in (("physics", physics), ("controller", controller),
                                                ("policy", policy), ("scan", loop))}


def component_profile(env_cfg: EnvConfig, limits, n: int, cfg: rpo.TrainConfig, log) -> dict:
    """Per piece of the high-level step at ``n`` envs: wall and device-busy time per
    high-level step, kernels per step (:func:`_component_programs`)."""
    env = BallBeamEnv(training.rl_env_config(with_solver_limits(env_cfg, limits)))
    state = bench.reset_batch(env, n)
    out = {}
    for name, fn in _component_programs(env, cfg).items():
        compiled = fn.lower(state).compile()
        jax.block_until_ready(compiled(state))
        t = bench.median_time(compiled, state)
        tr = trace_summary(compiled, (state,), top=3)
        out[name] = {"step_s": t / STEPS, "hlo": hlo_counts(compiled.as_text()),
                     "kernels_per_step": None if tr.get("kernels") is None else tr["kernels"] / STEPS,
                     "busy_per_step_s": None if tr.get("busy_s") is None else tr["busy_s"] / STEPS,
                     "top": tr.get("top")}
        log(f"  solver limits {limits.name}, {n:>7} envs, {name:<10}: {t / STEPS * 1e6:8.1f} us/step, "
            f"kernels/step {out[name]['kernels_per_step']}")
    return out


def eval_profile(env_cfg: EnvConfig, limits, eval_cfg: EvalConfig, log) -> dict:
    t, first = bench.eval_time(with_solver_limits(env_cfg, limits), eval_cfg, log)
    return {"eval_s": t, "eval_first_call_s": first}


def train_profile(env_cfg: EnvConfig, limits, cfg: rpo.TrainConfig, log, out=None,
                  on_part=None) -> dict:
    """One training call (``iterations_per_call`` iterations) of Table I's program, and the
    same with one epoch of one minibatch: the difference is the SGD. Each into ``out``
    (a new dict unless given), ``on_part()`` after each."""
    env = BallBeamEnv(training.rl_env_config(with_solver_limits(env_cfg, limits)))
    out = {} if out is None else out
    for name, c in (("full", cfg), ("one_minibatch", dataclasses.replace(
            cfg, num_epochs=1, num_minibatches=1))):
        tr = rpo.make_trainer(env, c)
        keys = rpo.seed_keys(c)
        ts = jax.jit(jax.vmap(tr.init))(keys)
        chunk = training.chunk_program(tr, c.iterations_per_call)
        t0 = time.perf_counter()
        ts = jax.block_until_ready(chunk(ts))[0]
        first = time.perf_counter() - t0
        t = bench.median_time(chunk, ts, repeats=2)
        again = [jax.device_get(chunk(ts)) for _ in range(2)]  # same input twice: same bits?
        same = all(np.array_equal(a, b) for a, b in zip(*(jax.tree_util.tree_leaves(x)
                                                           for x in again)))
        steps = c.iterations_per_call * c.steps_per_iteration * c.num_seeds
        out[name] = {"call_s": t, "first_call_s": first, "env_steps_per_s": steps / t,
                     "bit_identical_repeat": same}
        log(f"  solver limits {limits.name}, training {name}: {t:.3f} s per call, {steps / t:,.0f} env steps/s "
            f"(first call {first:.1f} s), repeat bit-identical {same}")
        if on_part is not None:
            on_part()
    return out


def run(env_cfg: EnvConfig, eval_cfg: EvalConfig, train_cfg: rpo.TrainConfig,
        sizes=(1000, 262144), limits_list=SOLVER_LIMITS, log=print, on_row=None) -> dict:
    """Every measurement for every solver limit, as one bench phase's document body;
    training (two compiles of the largest program) for the first and the last only.
    ``on_row(body)`` after each part of each setting (rollout, components, evaluation,
    each training call): a run cut off by a time limit keeps what it measured, a setting
    cut off midway with the parts it finished. (Phases written before the rename hold a
    row's limits under "caps".)"""
    rows = []
    keep = (lambda: on_row({"profile": rows})) if on_row is not None else (lambda: None)
    for i, limits in enumerate(limits_list):
        log(f"== solver limits {limits.name}")
        row = rollout_profile(env_cfg, limits, sizes, log)
        rows.append(row)
        keep()
        row["components"] = component_profile(env_cfg, limits, COMPONENT_ENVS, train_cfg, log)
        keep()
        row.update(eval_profile(env_cfg, limits, eval_cfg, log))
        keep()
        if i in (0, len(limits_list) - 1):
            row["training"] = {}
            train_profile(env_cfg, limits, train_cfg, log, out=row["training"], on_part=keep)
    return {"profile": rows}


def run_profile(train_cfg: rpo.TrainConfig, eval_cfg: EvalConfig = EvalConfig(),
                env_cfg: EnvConfig = EnvConfig(), out_dir: Path = results.RESULTS_DIR,
                tag: str = "profile", limits=None, log=print) -> dict:
    """This module's measurements (:func:`run`) as the bench phase ``tag`` of the device's
    bench file (bench.write_phase)."""
    limits = limits or SOLVER_LIMITS
    t0 = time.time()

    def write(body: dict, complete: bool) -> dict:
        """After every limit (complete=False until the last), as the bench writes its phases."""
        prov = results.provenance({"env": env_cfg, "train": train_cfg, "eval": eval_cfg,
                                   "solver_limits": [c.as_list() for c in limits]}, time.time() - t0,
                                  seeds=train_cfg.seeds)
        doc = dict(body, complete=complete, peak_memory_bytes=bench.peak_memory(), provenance=prov)
        bench.write_phase(bench.bench_path(out_dir), tag, doc)
        return doc

    body = run(env_cfg, eval_cfg, train_cfg, limits_list=limits, log=log,
               on_row=lambda b: write(b, complete=False))
    doc = write(body, complete=True)
    log(f"wrote {shown(bench.bench_path(out_dir))} (phase {tag!r})")
    return doc


def profile_rows(bench_doc: dict) -> list[dict]:
    """Every profiled solver-limit setting of a bench file, from every phase that holds a
    ``profile`` (phases written by separate calls, e.g. ``profile`` and ``profile-1x1``),
    each with the phase it came from."""
    out = []
    for tag, phase in sorted(bench_doc.get("phases", {}).items()):
        for row in phase.get("profile") or []:
            limits = row.get("solver_limits") or row.get("caps")  # "caps": before the rename
            out.append(dict(row, solver_limits=limits, phase=tag,
                            commit=str(phase.get("provenance", {}).get("git_commit", "?"))[:7]))
    return out


def _num(value, fmt: str) -> str:
    return "–" if value is None else fmt.format(value)


def table_md(bench_doc: dict) -> str:
    """The profile of a bench file as PERF.md's table: per solver-limit setting the smallest
    and largest batch (us per high-level step, env steps/s, kernels per step, the device's
    busy share), the step's pieces at the component batch, the evaluation and the training
    call with and without its SGD (the update's share is the difference over the whole),
    and the first calls of the evaluation and the training, where their compiles fall."""
    head = ("| solver limits (phase, commit) | small batch: us/step, kernels/step, busy | "
            "large batch: env steps/s | physics / controller / policy us/step (envs) | "
            "eval 1000 x 10 s | training env steps/s (one minibatch); update share | "
            "first call (compile): eval / training |")
    lines = [head, "|---|---|---|---|---|---|---|"]
    for row in profile_rows(bench_doc):
        sizes = sorted(row["sizes"].values(), key=lambda s: s["num_envs"])
        small, large = sizes[0], sizes[-1]
        comp = row.get("components") or {}
        pieces = " / ".join(f"{comp[k]['step_s'] * 1e6:,.0f}" if k in comp else "–"
                            for k in ("physics", "controller", "policy"))
        tr = row.get("training") or {}
        if "full" in tr and "one_minibatch" in tr:
            full, one = tr["full"], tr["one_minibatch"]
            share = 1.0 - one["call_s"] / full["call_s"]
            train = (f"{full['env_steps_per_s'] / 1e6:.2f}M ({one['env_steps_per_s'] / 1e6:.2f}M);"
                     f" {100 * share:.0f}%")
        else:
            train = "–"
        busy = small.get("busy_fraction")
        firsts = " / ".join(_num(v, "{:.1f} s") for v in (
            row.get("eval_first_call_s"), (tr.get("full") or {}).get("first_call_s")))
        lines.append(
            f"| {Setting.from_list(row['solver_limits']).label} ({row['phase']}, {row['commit']}) | "
            f"{small['step_s'] * 1e6:,.0f} us at {small['num_envs']:,}, "
            f"{small['kernels_per_step']:.0f}, {'–' if busy is None else f'{busy:.2f}'} | "
            f"{large['steps_per_s'] / 1e6:.2f}M at {large['num_envs']:,} | {pieces} "
            f"({COMPONENT_ENVS:,}) | {_num(row.get('eval_s'), '{:.2f} s')} | {train} | {firsts} |")
    return "\n".join(lines)

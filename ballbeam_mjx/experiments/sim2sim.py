"""``make sim2sim``: the evaluation protocol in MuJoCo's C engine beside MJX (docs/tools.md).

Why: every number in the tables comes from MJX (JAX, float32 on CPU and GPU). Here the same
controllers run from the same initial states on the same MjModel (``env.mj_model``) with
``mujoco.mj_step`` (C, float64), so a reader can check that the results do not depend on
MJX's implementation of the physics.

What runs where: the physics runs in C, one ``MjData`` per episode, stepped in a Python
loop. Everything else is the library's own JAX code, jitted and vmapped over the episodes
and called once per period: the 180 Hz SE(3) controller (control/geometric.control), the
60 Hz high-level controller, the command law clip(v + clip(a, +-a_max), +-v_max), the
observation [e, e', e'', v_b, theta, omega, v_rz, a_prev], termination and the metric
accumulator (evaluate.metric_*); the increment, the command law, the observation and the
termination test are env.py's own functions (env.increment, command_law, observe,
terminated), so the two paths cannot drift apart. It follows env.step and evaluate.rollout step for step:
n_low low-level periods per decision, n_sub physics steps per period with ctrl = the
thrusts, and each episode's state frozen from its termination on. Measurements go into the
JAX code as float32, as MJX's would; only the physics differs.

Where the engines disagree, the command measures why and writes it into the JSON ("notes"):
how far the error traces drift apart over time, and the same C rollout again from starts
moved by PERTURB_M (a few float32 roundings of the ball position). If that tiny change moves
a row's metrics as much as the engine switch does, the disagreement is the closed loop's
sensitivity, not a difference between the engines.
"""

from __future__ import annotations

import dataclasses
import functools
import time
from pathlib import Path
from typing import Any, NamedTuple, Optional, Sequence

import flax.struct
import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from .. import observation, registry, results
from ..cap import VelocityCap, limits
from ..config import ConfigError, EnvConfig, EvalConfig, parse_overrides
from ..constants import SIM2SIM_CONT_TOL_S, SIM2SIM_SR_TOL_PTS
from ..control import geometric
from ..control.base import Controller
from ..design.controllers import POLICY_PATH, Committed, load
from ..design.envs import full_env, pid_env
from ..design.lqr_design import GAINS_PATH as LQR_GAINS_PATH
from ..design.pid_search import GAINS_PATH as PID_GAINS_PATH
from .. import env as envlib
from ..env import BallBeamEnv, EnvState
from ..evaluate import (MetricAcc, evaluate, initial_states, metric_finish, metric_init,
                        metric_update, summarize)
from ..observation import IDX

DEFAULT_EPISODES = 200
PERTURB_M = 1e-6  # m, the start shift of the sensitivity control (~16 float32 ulps at 0.5 m)
DRIFT_TOL_M = 1e-3  # m, traces count as apart from here on (1/20 of the settle zone)
DRIFT_TIMES_S = (0.1, 1.0, 5.0, 10.0)


class Row(NamedTuple):
    """One table row: a name and the indices of its runs in the group's parameter batch."""

    name: str
    controller: str
    obs: str
    v_max: Optional[float]
    seeds: list
    index: tuple


class Group(NamedTuple):
    """Controllers that run in one batch: params and v_max have a leading axis P."""

    env: BallBeamEnv
    controller: Controller
    params: Any
    v_max: np.ndarray  # (P,) float32, inf = no cap
    rows: tuple


@flax.struct.dataclass
class HostState:
    """Everything of EnvState but the physics (in the MjData), plus the controller state
    and the metric accumulator; arrays [P, E]."""

    geo: geometric.GeoState
    cstate: Any
    v_cmd: jnp.ndarray
    e1: jnp.ndarray
    e2: jnp.ndarray
    p_g: jnp.ndarray
    v_max: jnp.ndarray
    full_obs: jnp.ndarray  # [P, E, observation.SIZE]
    done: jnp.ndarray
    acc: MetricAcc


# ---- the host-side hierarchy, jitted once per (env, controller) --------------------------
def _pe(fn, *axes):
    """vmap over episodes (inner) and over the parameter batch (outer)."""
    return jax.vmap(jax.vmap(fn, in_axes=axes), in_axes=tuple(0 for _ in axes))


@functools.lru_cache(maxsize=16)
def host_fns(env: BallBeamEnv, controller: Controller, settle_tol: float):
    """(start, decide, low, observe): env.step's and rollout's code around the physics."""
    task, geo_p, L = env.cfg.task, env.geo, env.cfg.physics.beam_length

    def start(params, init: EnvState, v_max):
        cstate = jax.vmap(lambda p: jax.vmap(lambda o: controller.init(p, o))(init.full_obs))(
            params)
        tile = lambda x: jnp.broadcast_to(x, v_max.shape + x.shape)
        acc = jax.vmap(lambda ae, d: metric_update(metric_init(), 0, ae, d, settle_tol))(
            jnp.abs(init.full_obs[:, IDX.e]), init.done)
        return HostState(geo=jax.tree_util.tree_map(tile, init.geo), cstate=cstate,
                         v_cmd=tile(init.v_cmd), e1=tile(init.e1), e2=tile(init.e2),
                         p_g=tile(init.p_g), v_max=jnp.broadcast_to(v_max[:, None], v_max.shape + init.t.shape),
                         full_obs=tile(init.full_obs), done=tile(init.done),
                         acc=jax.tree_util.tree_map(tile, acc))

    def decide_one(params, cstate, full_obs, v_cmd, v_meas, v_max):
        action, cstate_new = controller.act(params, cstate, full_obs)
        a = envlib.increment(task, action)
        return a, envlib.command_law(task, v_cmd, v_meas, a, v_max), cstate_new

    def decide(params, hs: HostState, v_meas):
        return _pe(decide_one, None, 0, 0, 0, 0, 0)(params, hs.cstate, hs.full_obs, hs.v_cmd,
                                                    v_meas, hs.v_max)

    def low(geo, pos, vel, rot, omega, v_cmd):
        ctl = lambda g, p, v, r, w, c: geometric.control(geo_p, g, p, v, r, w, env.tip_xy, c)
        return _pe(ctl, 0, 0, 0, 0, 0, 0)(geo, pos, vel, rot, omega, v_cmd)

    def observe(hs: HostState, k, a, v_cmd, cstate_new, geo_new, meas):
        p_b, v_b, theta, omega = meas
        e, full = envlib.observe(p_b, v_b, theta, omega, hs.p_g, hs.e1, hs.e2, v_cmd, a)
        done = envlib.terminated(task, L, p_b, theta)
        new = hs.replace(geo=geo_new, cstate=cstate_new, v_cmd=v_cmd, e1=e, e2=hs.e1,
                         full_obs=full, done=done)
        new = jax.tree_util.tree_map(
            lambda old, nw: jnp.where(jnp.reshape(hs.done, hs.done.shape + (1,) * (nw.ndim - 2)),
                                      old, nw), hs, new)
        acc = _pe(lambda ac, ae, d: metric_update(ac, k, ae, d, settle_tol), 0, 0, 0)(
            hs.acc, jnp.abs(new.full_obs[..., IDX.e]), new.done)
        return new.replace(acc=acc)

    return jax.jit(start), jax.jit(decide), jax.jit(low), jax.jit(observe)


# ---- the C-engine plant -----------------------------------------------------------------------
class Plant:
    """One MjData per episode (flattened [P * E]), stepped by ``mujoco.mj_step``; reads back
    the fields the hierarchy needs into float64 arrays after every low-level period."""

    def __init__(self, env: BallBeamEnv, init: EnvState, n_params: int):
        self.m, self.idx, self.n_sub = env.mj_model, env.idx, env.n_sub
        base = mujoco.MjData(self.m)
        mujoco.mj_forward(self.m, base)  # as env's data0: kinematics at qpos0
        # The MJX initial states' float32 values, so both engines start from the same point.
        qpos, qvel, ctrl = (np.asarray(x, np.float64) for x in
                            (init.data.qpos, init.data.qvel, init.data.ctrl))
        self.datas = []
        for _ in range(n_params):
            for e in range(qpos.shape[0]):
                d = mujoco.MjData(self.m)
                mujoco.mj_copyData(d, self.m, base)
                d.qpos[:], d.qvel[:], d.ctrl[:] = qpos[e], qvel[e], ctrl[e]
                self.datas.append(d)
        self.shape = (n_params, qpos.shape[0])
        n = len(self.datas)
        self.qpos, self.qvel = np.zeros((n, self.m.nq)), np.zeros((n, self.m.nv))
        self.rot = np.zeros((n, 9))
        self._read(np.ones(n, bool))

    def _read(self, which):
        b = self.idx.drone_body
        for i in np.flatnonzero(which):
            d = self.datas[i]
            self.qpos[i], self.qvel[i], self.rot[i] = d.qpos, d.qvel, d.xmat[b]

    def step(self, thrusts: np.ndarray, active: np.ndarray) -> None:
        """ctrl = thrusts, n_sub physics steps, for the episodes still running."""
        thrusts = np.asarray(thrusts, np.float64).reshape(-1, 4)
        for i in np.flatnonzero(active):
            d = self.datas[i]
            d.ctrl[:] = thrusts[i]
            for _ in range(self.n_sub):
                mujoco.mj_step(self.m, d)
        self._read(active)

    def drone(self):
        """(pos, vel, rot, omega) as float32 [P, E, ...]: what env._low_level reads."""
        q0, v0 = self.idx.drone_qpos, self.idx.drone_dof
        f = lambda x, *tail: np.asarray(x, np.float32).reshape(self.shape + tail)
        return (f(self.qpos[:, q0:q0 + 3], 3), f(self.qvel[:, v0:v0 + 3], 3),
                f(self.rot, 3, 3), f(self.qvel[:, v0 + 3:v0 + 6], 3))

    def measure(self):
        """(p_b, v_b, theta, omega_beam) and the drone's vertical velocity, float32 [P, E]."""
        i = self.idx
        f = lambda x: np.asarray(x, np.float32).reshape(self.shape)
        return ((f(self.qpos[:, i.ball_qpos]), f(self.qvel[:, i.ball_dof]),
                 f(self.qpos[:, i.beam_qpos]), f(self.qvel[:, i.beam_dof])),
                f(self.qvel[:, i.drone_dof + 2]))


# ---- rollouts in both engines ---------------------------------------------------------------
def c_rollout(group: Group, init: EnvState, n_steps: int, eval_cfg: EvalConfig):
    """The protocol's rollout with C physics: (per-episode metrics [P, E], e traces
    [P, E, n_steps + 1]), as evaluate.evaluate(..., batch_params=True) returns them."""
    env = group.env
    start, decide, low, observe = host_fns(env, group.controller, eval_cfg.settle_tol)
    params, v_max = group.params, jnp.asarray(group.v_max, jnp.float32)
    hs = start(params, init, v_max)
    plant = Plant(env, init, v_max.shape[0])
    e_trace = [np.asarray(hs.full_obs[..., IDX.e])]
    for k in range(1, n_steps + 1):
        a, v_cmd, cstate_new = decide(params, hs, plant.measure()[1])
        active = ~np.asarray(hs.done).reshape(-1)
        geo = hs.geo
        for _ in range(env.n_low):
            thrusts, geo = low(geo, *plant.drone(), v_cmd)
            plant.step(np.asarray(thrusts), active)
        hs = observe(hs, np.int32(k), a, v_cmd, cstate_new, geo, plant.measure()[0])
        e_trace.append(np.asarray(hs.full_obs[..., IDX.e]))
    metrics = metric_finish(hs.acc, n_steps, env.cfg.task.dt, eval_cfg)
    return jax.tree_util.tree_map(np.asarray, metrics), np.stack(e_trace, axis=-1)


def mjx_rollout(group: Group, eval_cfg: EvalConfig):
    """The same episodes through evaluate.evaluate (MJX): (metrics [P, E], e [P, E, T+1])."""
    per_ep, tr = evaluate(group.env, group.controller, group.params, eval_cfg,
                          keep_traces=True, batch_params=True, v_max=group.v_max)
    return jax.tree_util.tree_map(np.asarray, per_ep), np.asarray(tr["e"])


def shifted(env: BallBeamEnv, init: EnvState, shift_m: float) -> EnvState:
    """The same initial states with every ball moved by shift_m (a fresh equilibrium start)."""
    p_b = init.data.qpos[:, env.idx.ball_qpos] + jnp.float32(shift_m)
    return jax.vmap(lambda p, g: env.reset_to(p, p_g=g))(p_b, init.p_g)


# ---- the controllers ----------------------------------------------------------------------
def _stack(trees):
    return jax.tree_util.tree_map(lambda *x: jnp.stack(x), *trees)


def rl_group(loaded: Committed, n_seeds: Optional[int] = None) -> Group:
    """The committed policy (its first ``n_seeds`` seeds, or all) in its own env and cap."""
    seeds = loaded.rl_seeds[:n_seeds]
    params = jax.tree_util.tree_map(lambda x: x[:len(seeds)], loaded.rl_params)
    task = loaded.rl_env.cfg.task
    cap = VelocityCap.parse(task.v_max).limit
    row = Row(results.RowKey.of("rl", task.obs, task.v_max).label, "rl", task.obs, task.v_max,
              seeds, tuple(range(len(seeds))))
    return Group(loaded.rl_env, loaded.rl, params, np.full(len(seeds), cap, np.float32), (row,))


def entry_group(env_cfg: EnvConfig, name: str, gains: dict, caps: Sequence) -> Group:
    """A registered controller's committed parameters at ``caps``, one batch, in the env of
    the observation it reads (PID's own, as Table I's rows were made; the others the full)."""
    missing = [c for c in caps if c not in gains]
    entry = registry.get(name)
    if missing:
        raise ConfigError(f"no {entry.label} gains for v_max {missing}: see docs/extending.md")
    env = pid_env(env_cfg) if entry.obs == "pid" else full_env(env_cfg)
    rows = tuple(Row(results.RowKey.of(name, entry.obs, c).label, name, entry.obs, c, [0], (i,))
                 for i, c in enumerate(caps))
    return Group(env, entry.call("factory", env.cfg.task.dt),
                 _stack([jax.tree_util.tree_map(jnp.asarray, gains[c]) for c in caps]),
                 limits(caps), rows)


def build_groups(env_cfg: EnvConfig, policy_path: Path, pid_gains_path: Path,
                 lqr_gains_path: Path, rl_seeds: Optional[int] = None,
                 same_physics: bool = False) -> list[Group]:
    """RL, then every controller registered for the cross-check (registry.SIM2SIM) at its
    caps, one group each: PID at every cap, LQR at the RL row's cap (Tables I and III's
    rows). The RL group runs in its policy's env; ``same_physics``: with env_cfg's physics
    instead (the solver-limit comparison, experiments/fidelity.py, edits every group's)."""
    files = {"pid": pid_gains_path, "lqr": lqr_gains_path}
    loaded = load(registry.SIM2SIM, policy_path, files)
    if same_physics:
        loaded = loaded._replace(rl_env=loaded.rl_env.with_config(physics=env_cfg.physics))
    rl = rl_group(loaded, rl_seeds)
    return [rl] + [entry_group(env_cfg, e.name, loaded.gains[e.name],
                               registry.caps(e, registry.SIM2SIM, loaded.gains[e.name],
                                             loaded.rl_cap))
                   for e in registry.entries(registry.SIM2SIM) if e.name != "rl"]


# ---- comparison -----------------------------------------------------------------------------
def _metrics(per_ep: dict, row: Row) -> dict:
    """{metric: stat over the row's runs} (summaries per run, as the tables have them)."""
    per_run = [summarize({k: v[i] for k, v in per_ep.items()}) for i in row.index]
    return {k: results.stat([s[k] for s in per_run]) for k in results.METRIC_KEYS}


def _episode_changes(a: dict, b: dict, row: Row) -> dict:
    """How many episodes change SR or FR outcome, and how far CONT moves per episode."""
    idx = list(row.index)
    d_cont = np.abs(a["CONT_s"][idx] - b["CONT_s"][idx])
    return {"episodes": int(d_cont.size),
            "SR_changed": int(np.sum(a["SR"][idx] != b["SR"][idx])),
            "FR_changed": int(np.sum(a["FR"][idx] != b["FR"][idx])),
            "CONT_abs_diff_s": {"median": float(np.median(d_cont)), "max": float(d_cont.max())}}


def drift(e_a: np.ndarray, e_b: np.ndarray, hz: float) -> dict:
    """How two engines' error traces ([runs, E, T+1]) drift apart: the largest |delta e|
    over episodes after one step, at a few times and at the end, and when each episode
    first passes DRIFT_TOL_M."""
    d = np.abs(np.asarray(e_a, np.float64) - np.asarray(e_b, np.float64)).reshape(-1, e_a.shape[-1])
    n = d.shape[1] - 1
    at = {f"{k / hz:.4g}": float(d[:, k].max())
          for k in sorted({min(n, int(round(t * hz))) for t in DRIFT_TIMES_S})}
    apart = d > DRIFT_TOL_M
    first = apart.argmax(1)[apart.any(1)] / hz
    return {"max_abs_de_m_first_step": float(d[:, min(1, n)].max()),
            "max_abs_de_m_at_s": at, "max_abs_de_m_end": float(d[:, n].max()),
            "tol_m": DRIFT_TOL_M, "episodes": int(d.shape[0]), "episodes_apart": int(first.size),
            "first_apart_s_median": float(np.median(first)) if first.size else None,
            "first_apart_s_min": float(first.min()) if first.size else None}


def compare_row(row: Row, mjx: dict, c: dict, e_mjx, e_c, hz: float) -> dict:
    """The row of sim2sim.json: both engines' metrics, C minus MJX, the targets."""
    m_mjx, m_c = _metrics(mjx, row), _metrics(c, row)
    diff = {k: m_c[k]["mean"] - m_mjx[k]["mean"] for k in results.METRIC_KEYS}
    met = {"SR": abs(diff["SR"]) <= SIM2SIM_SR_TOL_PTS + 1e-9,
           "CONT_s": abs(diff["CONT_s"]) <= SIM2SIM_CONT_TOL_S + 1e-9}
    idx = list(row.index)
    return {"name": row.name, "controller": row.controller, "obs": row.obs, "v_max": row.v_max,
            "seeds": row.seeds, "mjx": m_mjx, "c": m_c, "diff_c_minus_mjx": diff,
            "met": dict(met, all=all(met.values())),
            "episode_changes": _episode_changes(mjx, c, row),
            "trace_drift": drift(e_mjx[idx], e_c[idx], hz)}


def sensitivity(row: Row, c: dict, c_shift: dict) -> dict:
    """The C engine against itself from starts moved by PERTURB_M: the noise floor the
    engine switch is measured against."""
    m, ms = _metrics(c, row), _metrics(c_shift, row)
    return {"shift_m": PERTURB_M,
            "diff_shifted_minus_c": {k: ms[k]["mean"] - m[k]["mean"] for k in results.METRIC_KEYS},
            "episode_changes": _episode_changes(c, c_shift, row)}


def explained(r: dict) -> bool:
    """A row that misses the target, whose changed SR outcomes the C engine reproduces by
    itself (at least half of them) from starts moved by PERTURB_M: the closed loop's
    sensitivity to rounding, not a difference between the engines."""
    s = r.get("c_sensitivity")
    return s is not None and (s["episode_changes"]["SR_changed"]
                              >= 0.5 * r["episode_changes"]["SR_changed"])


def _row_note(r: dict) -> str:
    """One failing row, in measured numbers: the engines' metrics, the outcome changes,
    the drift of the traces, and the C engine against itself from shifted starts."""
    ch, dr, s = r["episode_changes"], r["trace_drift"], r.get("c_sensitivity")
    median = dr["first_apart_s_median"]
    text = (f"{r['name']} misses the target: SR {r['mjx']['SR']['mean']:.1f} % (MJX) vs "
            f"{r['c']['SR']['mean']:.1f} % (C), CONT {r['mjx']['CONT_s']['mean']:.3f} vs "
            f"{r['c']['CONT_s']['mean']:.3f} s; {ch['SR_changed']} of {ch['episodes']} episodes "
            f"change their SR outcome. Its traces agree to {dr['max_abs_de_m_first_step']:.1e} m "
            f"after one step and pass {dr['tol_m'] * 1e3:g} mm apart in {dr['episodes_apart']} "
            f"of {dr['episodes']} episodes"
            + (f" (median {median:.2f} s)." if median is not None else "."))
    if s is None:
        return text
    sc, sd = s["episode_changes"], s["diff_shifted_minus_c"]
    same = explained(r)
    return text + (
        f" Moving every start by {s['shift_m'] * 1e6:g} um in the C engine alone changes "
        f"{sc['SR_changed']} SR outcomes (SR {sd['SR']:+.1f} points, CONT {sd['CONT_s']:+.3f} s): "
        + ("the engine switch moves this row no more than a perturbation far below float32 "
           "precision does, so the difference is this closed loop's sensitivity to rounding, "
           "not a difference between the engines." if same else
           "the closed loop's sensitivity explains less than half of the changed outcomes, so "
           "the engines themselves differ on this row."))


def explain(rows: list[dict]) -> str:
    """The "notes" paragraph of sim2sim.json, from the measurements of this run."""
    ok = [r for r in rows if r["met"]["all"]]
    drifts = [r["trace_drift"] for r in rows]
    worst = max(rows, key=lambda r: r["trace_drift"]["max_abs_de_m_end"])
    n_ep = sum(d["episodes"] for d in drifts)
    head = (
        f"{len(ok)} of {len(rows)} rows meet the target (|SR_C - SR_MJX| <= "
        f"{SIM2SIM_SR_TOL_PTS:g} points and |CONT_C - CONT_MJX| <= {SIM2SIM_CONT_TOL_S:g} s). "
        f"After one 60 Hz step the error traces of the two engines differ by at most "
        f"{max(d['max_abs_de_m_first_step'] for d in drifts):.1e} m (MJX runs in float32, the C "
        f"engine in float64; one float32 ulp of a 0.5 m position is "
        f"{float(np.spacing(np.float32(0.5))):.1e} m); at the end of the episodes by at most "
        f"{worst['trace_drift']['max_abs_de_m_end']:.1e} m ({worst['name']}). "
        f"{sum(d['episodes_apart'] for d in drifts)} of {n_ep} episodes ever drift more than "
        f"{DRIFT_TOL_M * 1e3:g} mm apart and "
        f"{sum(r['episode_changes']['SR_changed'] for r in rows)} change their SR outcome.")
    return " ".join([head] + [_row_note(r) for r in rows if not r["met"]["all"]])


def format_table(rows: list[dict]) -> str:
    head = (f"{'controller':<26} {'SR MJX':>7} {'SR C':>7} {'dSR':>6} {'CONT MJX':>9} "
            f"{'CONT C':>7} {'dCONT':>7} {'SR flips':>9}  target")
    lines = [head, "-" * len(head)]
    for r in rows:
        m, c, d = r["mjx"], r["c"], r["diff_c_minus_mjx"]
        lines.append(f"{r['name']:<26} {m['SR']['mean']:>7.1f} {c['SR']['mean']:>7.1f} "
                     f"{d['SR']:>+6.1f} {m['CONT_s']['mean']:>9.3f} {c['CONT_s']['mean']:>7.3f} "
                     f"{d['CONT_s']:>+7.3f} {r['episode_changes']['SR_changed']:>9}  "
                     f"{'met' if r['met']['all'] else 'MISSED'}")
    return "\n".join(lines)


# ---- the command ----------------------------------------------------------------------------
def run(env_cfg: EnvConfig, eval_cfg: EvalConfig, out_path: Path, policy_path: Path,
        pid_gains_path: Path, lqr_gains_path: Path, rl_seeds: Optional[int] = None,
        log=print, same_physics: bool = False) -> dict:
    """Both engines on every group's episodes, the comparison, sim2sim.json."""
    t0 = time.time()
    groups = build_groups(env_cfg, policy_path, pid_gains_path, lqr_gains_path, rl_seeds,
                          same_physics)
    rows, timing = [], {}
    for g in groups:
        hz = g.env.cfg.task.high_level_hz
        n_steps = int(round(eval_cfg.duration_s * hz))
        init = initial_states(g.env, eval_cfg.seed, eval_cfg.episodes)
        t1 = time.time()
        mjx, e_mjx = mjx_rollout(g, eval_cfg)
        t2 = time.time()
        c, e_c = c_rollout(g, init, n_steps, eval_cfg)
        t3 = time.time()
        c_shift = None
        for row in g.rows:
            r = compare_row(row, mjx, c, e_mjx, e_c, hz)
            if not r["met"]["all"]:
                if c_shift is None:
                    c_shift = c_rollout(g, shifted(g.env, init, PERTURB_M), n_steps, eval_cfg)[0]
                r["c_sensitivity"] = sensitivity(row, c, c_shift)
            rows.append(r)
        timing[g.controller.name] = {"mjx_s": round(t2 - t1, 1), "c_s": round(t3 - t2, 1),
                                     "c_shifted_s": round(time.time() - t3, 1)}
        log(f"  {g.controller.name}: {len(g.v_max)} run(s) x {eval_cfg.episodes} episodes, "
            f"MJX {t2 - t1:.1f} s, C {t3 - t2:.1f} s"
            + (f", shifted C {time.time() - t3:.1f} s" if c_shift is not None else ""))
    return _write(rows, timing, env_cfg, eval_cfg, out_path, policy_path, pid_gains_path,
                  lqr_gains_path, t0, log)


def _write(rows, timing, env_cfg, eval_cfg, out_path, policy_path, pid_gains_path,
           lqr_gains_path, t0, log) -> dict:
    prov = results.provenance({"env": env_cfg, "eval": eval_cfg, "policy": str(policy_path),
                               "pid_gains": str(pid_gains_path),
                               "lqr_gains": str(lqr_gains_path), "perturb_m": PERTURB_M},
                              time.time() - t0, seeds=rows[0]["seeds"])
    doc = {"table": "sim2sim",
           "eval": {"episodes": eval_cfg.episodes, "duration_s": eval_cfg.duration_s,
                    "seed": eval_cfg.seed, "p_g": env_cfg.task.p_g},
           "engines": {"mjx": f"mujoco.mjx {mujoco.__version__} (JAX, float32, {results.device_name()})",
                       "c": f"mujoco.mj_step {mujoco.__version__} (C, float64, CPU)"},
           "targets": {"SR_points": SIM2SIM_SR_TOL_PTS, "CONT_s": SIM2SIM_CONT_TOL_S},
           "all_met": all(r["met"]["all"] for r in rows),
           "rows": rows, "notes": explain(rows), "timing_s": timing, "provenance": prov}
    results.atomic_write_json(out_path, doc)
    log(format_table(rows))
    log(doc["notes"])
    return doc


def add_parser(sub, common) -> None:
    p = sub.add_parser("sim2sim", help="RL, PID and LQR on the evaluation protocol in MuJoCo's "
                                       "C engine beside MJX -> sim2sim.json")
    common(p)
    p.add_argument("--out-dir", default=str(results.RESULTS_DIR),
                   help="where sim2sim.json goes (default experiments/results)")
    p.add_argument("--policy", help="RL policy file (default experiments/results/policies/rl_full.msgpack)")
    p.add_argument("--pid-gains", help="PID gains file (default experiments/configs/pid_gains.json)")
    p.add_argument("--lqr-gains", help="LQR gains file (default experiments/configs/lqr_gains.json)")
    p.add_argument("--rl-seeds", type=int, help="only the policy's first N seeds (default all)")
    p.set_defaults(func=cmd_sim2sim)


def cmd_sim2sim(args, settings) -> None:
    """--episodes (or --set eval.episodes=N) defaults to DEFAULT_EPISODES here, not to the
    1000 of Table I: 200 episodes resolve SR to a few points, enough for the 2-point target
    when the engines agree episode by episode."""
    if args.rl_seeds is not None and args.rl_seeds < 1:
        raise ConfigError(f"--rl-seeds must be >= 1, got {args.rl_seeds}")
    ev = settings.eval
    if args.episodes is None and not any(o.keys == ("eval", "episodes")
                                         for o in parse_overrides(args.overrides)):
        ev = dataclasses.replace(ev, episodes=DEFAULT_EPISODES)
    print(f"sim2sim: {ev.episodes} episodes x {ev.duration_s:g} s (seed {ev.seed}) in MJX and "
          f"in MuJoCo's C engine")
    run(settings.env, ev, Path(args.out_dir) / "sim2sim.json",
        Path(args.policy) if args.policy else POLICY_PATH,
        Path(args.pid_gains) if args.pid_gains else PID_GAINS_PATH,
        Path(args.lqr_gains) if args.lqr_gains else LQR_GAINS_PATH, args.rl_seeds)

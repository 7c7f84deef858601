"""One rollout-and-metrics path for every controller (docs/task.md, evaluation).

PID, LQR and RL policies all go through :func:`rollout`; the metrics are accumulated
online by :func:`metric_update` (so thousands of PID candidates need no stored
trajectories) and the same accumulator computes them from a given trajectory in tests.

Metrics per episode, with |e| sampled at t_k = k dt, k = 0..T (T dt = 10 s):
  SR    |e_T| < success_tol and the episode did not terminate early
  SE    |e| at the end (at termination for terminated episodes), in mm
  CONT  the time from which |e| <= settle_tol holds until the end; duration if never
  CLIT  the first time |e| <= settle_tol; duration if never
  FR    the episode terminated early (beam over theta_max or ball off the beam)
A terminated episode counts as out of the zone from its termination on.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any, Optional

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np

from . import observation, sensing
from .config import EvalConfig
from .control.base import Controller
from .env import BallBeamEnv, EnvState
from .observation import IDX


@flax.struct.dataclass
class MetricAcc:
    last_out: jnp.ndarray  # last step index outside the zone (-1: none yet)
    first_in: jnp.ndarray  # first step index inside the zone (-1: none yet)
    final_abs_e: jnp.ndarray
    terminated: jnp.ndarray


def metric_init() -> MetricAcc:
    m1 = jnp.asarray(-1, jnp.int32)
    return MetricAcc(last_out=m1, first_in=m1, final_abs_e=jnp.zeros((), jnp.float32),
                     terminated=jnp.zeros((), bool))


def metric_update(acc: MetricAcc, k, abs_e, done, settle_tol: float) -> MetricAcc:
    """Fold in sample k. Once terminated, an episode stays out of the zone and keeps the
    |e| it had at termination, whatever is recorded after it."""
    terminated = acc.terminated | done
    inside = (abs_e <= settle_tol) & ~terminated
    return MetricAcc(
        last_out=jnp.where(inside, acc.last_out, k).astype(jnp.int32),
        first_in=jnp.where(inside & (acc.first_in < 0), k, acc.first_in).astype(jnp.int32),
        final_abs_e=jnp.where(acc.terminated, acc.final_abs_e, abs_e).astype(jnp.float32),
        terminated=terminated)


def metric_finish(acc: MetricAcc, n_steps: int, dt: float, cfg: EvalConfig) -> dict:
    """Per-episode metrics (SR, FR as 0/1; SE in mm; CONT, CLIT in s)."""
    duration = n_steps * dt
    settled = acc.last_out < n_steps  # inside the zone at the last sample
    cont = jnp.where(settled, (acc.last_out + 1) * dt, duration)
    clit = jnp.where(acc.first_in >= 0, acc.first_in * dt, duration)
    success = (~acc.terminated) & (acc.final_abs_e < cfg.success_tol)
    return {"SR": success.astype(jnp.float32), "SE_mm": acc.final_abs_e * 1000.0,
            "CONT_s": jnp.minimum(cont, duration), "CLIT_s": jnp.minimum(clit, duration),
            "FR": acc.terminated.astype(jnp.float32)}


def episode_metrics(abs_e, done, dt: float, cfg: EvalConfig = EvalConfig()) -> dict:
    """Metrics of one trajectory given as arrays of length T+1 (index 0 = initial state)."""
    abs_e = jnp.asarray(abs_e, jnp.float32)
    done = jnp.asarray(done, bool)

    def body(acc, x):
        k, ae, d = x
        return metric_update(acc, k, ae, d, cfg.settle_tol), None

    ks = jnp.arange(abs_e.shape[0], dtype=jnp.int32)
    acc, _ = jax.lax.scan(body, metric_init(), (ks, abs_e, done))
    return metric_finish(acc, abs_e.shape[0] - 1, dt, cfg)


def summarize(per_episode: dict) -> dict:
    """Means over episodes, in the units of the tables (SR and FR in %)."""
    out = {}
    for key, value in per_episode.items():
        mean = float(np.mean(np.asarray(value)))
        out[key] = 100.0 * mean if key in ("SR", "FR") else mean
    return out


TRACE_KEYS = ("e", "a", "v_rz", "theta", "omega", "v_b", "v_drone", "tension")


@flax.struct.dataclass
class Disturbance:
    """Perturbations of one episode as data (traced), so one compile serves every
    robustness condition. Steps are high-level steps; -1 means never."""

    switch_step: jnp.ndarray  # int32: from this step the goal is switch_to
    switch_to: jnp.ndarray
    impulse_step: jnp.ndarray  # int32: the ball's velocity jumps by impulse_dv here
    impulse_dv: jnp.ndarray
    noise_scale: jnp.ndarray  # Gaussian observation noise, times sensing.NOISE_STD
    delay: jnp.ndarray  # int32 0 or 1: the controller sees the previous step's observation

    @classmethod
    def make(cls, switch_step=-1, switch_to=0.5, impulse_step=-1, impulse_dv=0.0,
             noise_scale=0.0, delay=0) -> "Disturbance":
        i, f = (lambda x: jnp.asarray(x, jnp.int32)), (lambda x: jnp.asarray(x, jnp.float32))
        return cls(i(switch_step), f(switch_to), i(impulse_step), f(impulse_dv),
                   f(noise_scale), i(delay))


def perturb(env: BallBeamEnv, controller: Controller, params: Any, dist: Disturbance, k,
            state: EnvState, sens: sensing.SensorState, cstate):
    """The disturbances due at step k: a goal switch and a ball impulse.

    The switch is bumpless: every stored error (the env's e_{k-1} and e_{k-2}, the sensors'
    previous noisy e's, the controller's own history) moves with the goal, as if the new
    goal had always held, so e' and e'' go on measuring the ball's motion instead of
    jumping by the goal change. Returns (state, sensor state, controller state)."""
    p_g = jnp.where(k == dist.switch_step, dist.switch_to, state.p_g)
    shift = state.p_g - p_g  # e = p_b - p_g: every stored e moves by this
    state = state.replace(p_g=p_g, full_obs=state.full_obs.at[IDX.e].add(shift),
                          e1=state.e1 + shift, e2=state.e2 + shift)
    kick = jnp.where(k == dist.impulse_step, dist.impulse_dv, 0.0)
    qvel = state.data.qvel.at[env.idx.ball_dof].add(kick)
    state = state.replace(data=state.data.replace(qvel=qvel))
    return state, sensing.shift_goal(sens, shift), controller.retarget(params, cstate, shift)


def rollout(env: BallBeamEnv, controller: Controller, params: Any, init_state: EnvState,
            n_steps: int, keep_traces: bool = False, eval_cfg: EvalConfig = EvalConfig(),
            disturbance: Optional[Disturbance] = None, key=None, model=None,
            keep_qpos: bool = False, history: int = 0):
    """Roll one episode out for n_steps high-level steps; the state freezes at termination.

    Returns (per-episode metrics, traces or None). Traces hold TRACE_KEYS at t_0..t_T, and
    with ``keep_qpos`` also "qpos" [T+1, nq] (for rendering, ballbeam_mjx/render.py).
    vmap it over initial states (episodes) and/or params (candidate gains, seeds).
    ``disturbance`` (with ``key`` for the noise) perturbs the episode and puts the
    observation through the sensing pipeline (ballbeam_mjx/sensing.py; ``history`` > 0:
    the controller sees the last ``history`` observations, newest first); ``model``
    replaces the MJX model (robustness suite). Without them this is the nominal protocol.
    """
    dt = env.cfg.task.dt
    dz = env.idx.drone_dof + 2
    dist = Disturbance.make() if disturbance is None and history > 0 else disturbance

    def record(state: EnvState, a):
        f = observation.fields(state.full_obs)
        return {"e": f.e, "a": a, "v_rz": state.v_cmd, "theta": f.theta, "omega": f.omega,
                "v_b": f.v_b,
                "v_drone": state.data.qvel[dz], "tension": state.tension,
                **({"qpos": state.data.qpos} if keep_qpos else {})}

    def body(carry, k):
        state, cstate, acc, sens = carry
        obs_in = state.full_obs
        if dist is not None:
            state, sens, cstate = perturb(env, controller, params, dist, k - 1, state, sens, cstate)
            obs_in, sens = sensing.observe(sens, state.full_obs, dist.noise_scale, dist.delay)
        action, cstate_new = controller.act(params, cstate, obs_in)
        nxt = env.step(state, action, model)
        nxt = jax.tree_util.tree_map(lambda old, new: jnp.where(state.done, old, new), state, nxt)
        cstate_new = jax.tree_util.tree_map(
            lambda old, new: jnp.where(state.done, old, new), cstate, cstate_new)
        acc = metric_update(acc, k, jnp.abs(nxt.full_obs[IDX.e]), nxt.done, eval_cfg.settle_tol)
        out = record(nxt, jnp.where(state.done, 0.0, nxt.a_prev)) if keep_traces else None
        return (nxt, cstate_new, acc, sens), out

    acc = metric_update(metric_init(), 0, jnp.abs(init_state.full_obs[IDX.e]), init_state.done,
                        eval_cfg.settle_tol)
    cstate = controller.init(params, init_state.full_obs)
    sens = ()
    if dist is not None:
        sens = sensing.init(init_state.full_obs, jax.random.PRNGKey(0) if key is None else key,
                            history)
    ks = jnp.arange(1, n_steps + 1, dtype=jnp.int32)
    carry = batched_like((init_state, cstate, acc, sens), (params, init_state, dist, key, model))
    (final, _, acc, _), traces = jax.lax.scan(body, carry, ks)
    metrics = metric_finish(acc, n_steps, dt, eval_cfg)
    if keep_traces:
        first = record(init_state, jnp.zeros((), jnp.float32))
        traces = jax.tree_util.tree_map(lambda f, r: jnp.concatenate([f[None], r]), first, traces)
    return metrics, traces


def batched_like(carry, inputs):
    """``carry`` unchanged, but under ``vmap`` batched along every axis any of ``inputs``
    is. Why: a scan whose carry starts unbatched (a controller's zero state, the metric
    accumulators) but leaves its body batched is batched again until the carry's axes
    settle, one full pass over the body's jaxpr (the MJX step) per round and per vmap
    level: several seconds of tracing per evaluation program. ``where(False, ...)``
    costs nothing once compiled (XLA drops the dead branch)."""
    leaves = [x for x in jax.tree_util.tree_leaves(inputs)
              if isinstance(x, jax.Array) and x.size and jnp.issubdtype(x.dtype, jnp.number)]
    if not leaves:
        return carry
    ref = sum(jnp.ravel(x)[0].astype(jnp.float32) for x in leaves)
    return jax.tree_util.tree_map(lambda x: jnp.where(False, ref.astype(x.dtype), x), carry)


def initial_states(env: BallBeamEnv, seed: int, episodes: int, p_g=None) -> EnvState:
    """The fixed set of initial states drawn from ``seed`` (same for every controller);
    ``p_g`` moves the goal (the same ball positions, another target)."""
    keys = jax.random.split(jax.random.PRNGKey(seed), episodes)
    p_b = jax.vmap(lambda k: env.sample_ball(k, outside_goal=False))(keys)
    return jax.vmap(lambda p: env.reset_to(p, p_g=p_g))(p_b)


def example_episode(e) -> int:
    """The evaluation episode the figures show: the one whose ball starts farthest out
    (``e``: error traces [episodes, T+1]; the initial states are the same for everyone)."""
    return int(np.argmax(np.abs(np.asarray(e)[:, 0])))


# The inputs of one episode's rollout, in the order every evaluation program takes them:
# the controller's params, the velocity cap, the initial state, the disturbance (None: the
# nominal protocol), the sensors' noise key and MJX model fields swapped into env.model.
EPISODE_INPUTS = ("params", "v_max", "state", "disturbance", "key", "model")


def along(*inputs: str) -> tuple:
    """One vmap level's in_axes over EPISODE_INPUTS: axis 0 of the named inputs, the
    others shared along it."""
    unknown = set(inputs) - set(EPISODE_INPUTS)
    if unknown:
        raise ValueError(f"not an episode input: {sorted(unknown)}")
    return tuple(0 if name in inputs else None for name in EPISODE_INPUTS)


EPISODES = along("state", "key")  # each episode its initial state and noise key
RUNS = along("params", "v_max")  # each run (seed, candidate, cap) its params and cap


@functools.lru_cache(maxsize=64)
def program(env: BallBeamEnv, controller: Controller, cfg: EvalConfig, axes: tuple,
            keep_traces: bool = False, draw_set: bool = False):
    """The jitted evaluation program ``fn(params, v_max, state, disturbance, key, model)``
    (EPISODE_INPUTS): one ``cfg.duration_s`` episode of :func:`rollout`, vmapped once per
    entry of ``axes``, innermost first, each entry the in_axes of a level (:func:`along`),
    e.g. (EPISODES, RUNS); it returns (metrics, traces or None) with one leading axis per
    level, outermost first. Every evaluation is one of these: the protocol
    (:func:`evaluate`), the robustness suite (conditions as model fields, initial states,
    disturbances and noise keys) and Table V's grid (runs x noise conditions).
    ``draw_set``: ``fn(params, v_max)`` on the evaluation set of ``cfg.seed``, drawn inside
    the program (the nominal protocol). Cached: one compile per env, controller, protocol
    and axes."""
    n_steps = int(round(cfg.duration_s * env.cfg.task.high_level_hz))

    def one(params, v_max, state, dist, key, fields):
        model = None if fields is None else env.model.replace(**fields)
        return rollout(env, controller, params, state.replace(v_max=v_max), n_steps,
                       keep_traces, cfg, dist, key, model)

    run = one
    for in_axes in axes:
        run = jax.vmap(run, in_axes=in_axes)
    if draw_set:
        return jax.jit(lambda params, v_max: run(
            params, v_max, initial_states(env, cfg.seed, cfg.episodes), None, None, None))
    return jax.jit(run)


@functools.lru_cache(maxsize=64)
def make_evaluator(env: BallBeamEnv, controller: Controller, cfg: EvalConfig,
                   keep_traces: bool = False, batch_params: bool = False,
                   disturbed: bool = False):
    """The jitted evaluation ``fn(params, v_max)`` on the fixed evaluation set (cached: one
    compile per env/controller/protocol, however often it is called). ``disturbed``:
    ``fn(params, v_max, disturbance)``, every episode with its own noise key
    (sensing.noise_keys of the set's seed: the same draws for every controller); its
    program takes the initial states as an argument, so sets of one size from different
    seeds (the search's two stages) share one compile."""
    cfg.validate()
    axes = (EPISODES, RUNS) if batch_params else (EPISODES,)
    if not disturbed:
        return program(env, controller, cfg, axes, keep_traces, draw_set=True)
    run = program(env, controller, dataclasses.replace(cfg, seed=0), axes, keep_traces)
    states = initial_states(env, cfg.seed, cfg.episodes)
    keys = sensing.noise_keys(cfg.seed, cfg.episodes)
    return lambda params, v_max, dist: run(params, v_max, states, dist, keys, None)


def evaluate(env: BallBeamEnv, controller: Controller, params: Any,
             cfg: EvalConfig = EvalConfig(), keep_traces: bool = False,
             batch_params: bool = False, v_max=None, disturbance: Optional[Disturbance] = None):
    """Evaluate on the fixed evaluation set. With ``batch_params`` the leading axis of
    ``params`` (and of ``v_max``, if given) indexes independent runs (seeds, candidates,
    caps): all run at once. ``v_max`` overrides the env's velocity cap (inf = none).
    ``disturbance`` (one for all runs) perturbs every episode, e.g. sensor noise.

    Returns (per-episode metrics [params?, episodes], traces or None).
    """
    if v_max is None:
        v_max = env.v_max
    v_max = jnp.asarray(v_max, jnp.float32)
    if batch_params and v_max.ndim == 0:
        n = jax.tree_util.tree_leaves(params)[0].shape[0]
        v_max = jnp.full((n,), v_max)
    if disturbance is None:
        return make_evaluator(env, controller, cfg, keep_traces, batch_params)(params, v_max)
    return make_evaluator(env, controller, cfg, keep_traces, batch_params, True)(
        params, v_max, disturbance)


def on_other_sets(env: BallBeamEnv, controller: Controller, params: Any, cfg: EvalConfig,
                  seeds, batch_params: bool = False, v_max=None) -> list[dict]:
    """Per-episode metrics of the same evaluation on the sets drawn from ``seeds``: one
    compiled program for all of them (the disturbed program takes the initial states as an
    argument; with no disturbance its rollout is the nominal one up to float order)."""
    return [jax.tree_util.tree_map(np.asarray, evaluate(
        env, controller, params, dataclasses.replace(cfg, seed=s), batch_params=batch_params,
        v_max=v_max, disturbance=Disturbance.make())[0]) for s in seeds]


def rollouts(env: BallBeamEnv, controller: Controller, params: Any, p_b0, duration_s: float = 10.0,
             v_max=None, eval_cfg: EvalConfig = EvalConfig(), keep_qpos: bool = False):
    """Chosen initial ball positions through the same rollout: (metrics, traces) per start.

    For notebooks and figures; ``v_max`` overrides the env's cap (inf = none); ``keep_qpos``
    adds a "qpos" trace [starts, T+1, nq] (the video, ballbeam_mjx/render.py).
    """
    n_steps = int(round(duration_s * env.cfg.task.high_level_hz))
    v_max = env.v_max if v_max is None else v_max
    init = jax.vmap(env.reset_to)(jnp.asarray(p_b0, jnp.float32))
    init = init.replace(v_max=jnp.full(init.t.shape, v_max, jnp.float32))
    run = jax.jit(jax.vmap(lambda s: rollout(env, controller, params, s, n_steps, True, eval_cfg,
                                             keep_qpos=keep_qpos)))
    metrics, traces = run(init)
    return jax.tree_util.tree_map(np.asarray, metrics), jax.tree_util.tree_map(np.asarray, traces)

"""The drone ball-balancing environment: pure ``reset`` and ``step`` that jit and vmap.

One ``step`` is one 60 Hz high-level decision: the velocity increment a is clipped to
+-a_max and integrated into the vertical velocity command v_rz (capped at v_max), then the
180 Hz SE(3) controller tracks it for three low-level periods of MJX physics (a
``lax.scan``). Observations, reward and termination follow docs/task.md (the MDP).
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Optional

import flax.struct
import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from . import observation, small_linalg
from .cap import VelocityCap
from .config import ConfigError, EnvConfig, RewardConfig
from .control import geometric
from .model import load_mjmodel, static_rope_tension


@flax.struct.dataclass
class EnvState:
    data: mjx.Data
    geo: geometric.GeoState
    v_cmd: jnp.ndarray  # v_rz, the vertical velocity command the low level tracks
    a_prev: jnp.ndarray  # last applied (clipped) increment
    e1: jnp.ndarray  # e_{t-1}
    e2: jnp.ndarray  # e_{t-2}
    p_g: jnp.ndarray  # goal (per episode, so goal switches are a state edit)
    e_goal: jnp.ndarray  # goal neighbourhood (per episode, for the curriculum)
    v_max: jnp.ndarray  # velocity cap (inf = none); state, so one compile serves every cap
    obs_mask: jnp.ndarray  # [SIZE] 0/1: fields the actor may read (state, so subsets vmap)
    obs: jnp.ndarray  # actor observation: observation.actor_input of the layout's fields
    full_obs: jnp.ndarray  # the whole vector (observation.py), for the critic and for logging
    reward: jnp.ndarray
    done: jnp.ndarray  # terminated (beam over theta_max or ball off the beam)
    t: jnp.ndarray  # high-level steps since reset (int32)
    tension: jnp.ndarray  # rope tension (N), for tests and plots


# MuJoCo's step as its own jitted function, called inside every program that steps the
# plant: JAX traces it once per process and model layout, and every later program
# (training, the evaluations, the searches) reuses that trace instead of tracing MJX's
# Python again (about 2.5 s a program on a CPU). XLA inlines it, so the compiled programs
# are unchanged. Two traces: MJX's Cholesky factorisations and solves through the library
# (LAPACK, cuSOLVER) or as straight-line code (small_linalg.py, physics.small_linalg).
def _mjx_step_small_linalg(model, data):
    with small_linalg.in_mjx():
        return mjx.step(model, data)


PHYSICS_STEPS = {False: jax.jit(mjx.step), True: jax.jit(_mjx_step_small_linalg)}


# Where physics.small_linalg is None (the default): on which backends MJX's Cholesky runs
# as straight-line code. None yet: the fidelity check holds it on a GPU (1/1us, PERF.md),
# but the committed GPU tables were made with the library's, and the default changes with
# them (drift.py names every row made with the other one).
STRAIGHT_LINE_BACKENDS: frozenset = frozenset()


def straight_line_linalg(physics, backend: Optional[str] = None) -> bool:
    """Whether MJX's Cholesky runs as straight-line code: ``physics.small_linalg``, or where
    it is None (the default) on STRAIGHT_LINE_BACKENDS (``backend``: JAX's default; any
    accelerator is "gpu")."""
    if physics.small_linalg is not None:
        return bool(physics.small_linalg)
    backend = backend or jax.default_backend()
    return ("cpu" if backend == "cpu" else "gpu") in STRAIGHT_LINE_BACKENDS


def physics_step(physics):
    """The jitted MuJoCo step for ``physics`` (a PhysicsConfig): straight-line Cholesky or
    the library's (:func:`straight_line_linalg`)."""
    return PHYSICS_STEPS[straight_line_linalg(physics)]


def _strong(tree):
    """Strip weak types so the second jitted call does not recompile (docs/task.md, pitfalls)."""
    return jax.tree_util.tree_map(
        lambda x: jnp.asarray(x, dtype=x.dtype) if isinstance(x, jax.Array) else x, tree)


class BallBeamEnv:
    """Holds the compiled model and constants; ``reset``/``step`` are pure functions of state."""

    def __init__(self, cfg: EnvConfig = EnvConfig()):
        self.cfg = cfg.validate()
        self.mj_model, self.idx = load_mjmodel(cfg.physics)
        self.model = mjx.put_model(self.mj_model)
        task = cfg.task
        self.n_low = task.n_low
        self.n_sub = int(round((1.0 / task.low_level_hz) / cfg.physics.physics_dt))
        self.geo = geometric.make_params(cfg.physics, cfg.geometric, 1.0 / task.low_level_hz)
        # The actor's layout: the slots of its network (observation.actor_input).
        self.layout = observation.subset(task.obs)
        self.obs_idx = np.asarray(self.layout.indices)
        self.obs_size = self.layout.size
        data = mujoco.MjData(self.mj_model)
        mujoco.mj_forward(self.mj_model, data)
        # Host round trip: uncommitted arrays, so reset's output and step's output hit the
        # same compiled executable (committed inputs would compile a second time).
        self._data0 = _strong(jax.tree_util.tree_map(
            lambda x: jnp.asarray(np.asarray(x)) if isinstance(x, jax.Array) else x,
            mjx.put_data(self.mj_model, data)))
        self.tip_xy = jnp.asarray([cfg.physics.beam_length, 0.0], jnp.float32)
        self.v_max = VelocityCap.parse(task.v_max).limit  # traced: inf is no cap
        # One trace of the step per env, reused by every program built on it (see
        # physics_step); the model is an argument, so a perturbed one needs no new trace.
        self._step = jax.jit(self._step_with)

    # ---- reset -------------------------------------------------------------------------
    def sample_ball(self, key, e_goal=None, p_g=None, outside_goal=None) -> jnp.ndarray:
        """Ball start on [init_low, init_high]; outside |e| < e_goal if the task asks
        (``outside_goal`` overrides: the evaluation set is always the plain uniform draw)."""
        task = self.cfg.task
        lo, hi = task.init_low, task.init_high
        p_g = task.p_g if p_g is None else p_g
        outside = task.init_outside_goal if outside_goal is None else outside_goal
        if not outside:
            return jax.random.uniform(key, (), minval=lo, maxval=hi)
        e_goal = task.e_goal if e_goal is None else e_goal
        a, b = jnp.clip(p_g - e_goal, lo, hi), jnp.clip(p_g + e_goal, lo, hi)
        u = jax.random.uniform(key, (), minval=0.0, maxval=(a - lo) + (hi - b))
        return jnp.where(u < a - lo, lo + u, b + u - (a - lo))

    def reset_to(self, p_b, p_g=None, e_goal=None, obs_mask=None, plant=None) -> EnvState:
        """Equilibrium start with the ball at rest at p_b: level beam, taut rope, hover.
        ``plant`` (randomize.Plant): start from that plant's equilibrium instead (its qpos0
        and static rope load); step it with ``model=randomize.swap(env.model, plant)``."""
        task = self.cfg.task
        p_b = jnp.asarray(p_b, jnp.float32)
        p_g = jnp.asarray(task.p_g if p_g is None else p_g, jnp.float32)
        e_goal = jnp.asarray(task.e_goal if e_goal is None else e_goal, jnp.float32)
        mask = (jnp.ones(observation.SIZE, jnp.float32) if obs_mask is None
                else jnp.asarray(obs_mask, jnp.float32))
        data = self._data0
        if plant is None:
            qpos = data.qpos.at[self.idx.ball_qpos].set(p_b)
            load = static_rope_tension(self.cfg.physics, p_b)
        else:
            qpos = plant.qpos0.astype(data.qpos.dtype).at[self.idx.ball_qpos].set(p_b)
            load = static_rope_tension(self.cfg.physics, p_b, plant.ball_mass, plant.beam_mass)
        geo_state = geometric.init_state(self.geo, load)
        thrusts = self.geo.thrust_coeff * geo_state.rotor_speed**2
        data = data.replace(qpos=qpos, qvel=jnp.zeros_like(data.qvel), ctrl=thrusts)
        e0 = p_b - p_g
        zero = jnp.zeros((), jnp.float32)
        full = observation.vector(observation.Fields(*[zero] * observation.SIZE)._replace(e=e0))
        state = EnvState(
            data=data, geo=geo_state, v_cmd=zero, a_prev=zero, e1=e0, e2=e0, p_g=p_g,
            e_goal=e_goal, v_max=jnp.asarray(self.v_max, jnp.float32), obs_mask=mask,
            obs=observation.actor_input(full, mask, self.obs_idx), full_obs=full, reward=zero,
            done=jnp.zeros((), bool), t=jnp.zeros((), jnp.int32),
            tension=jnp.asarray(load, jnp.float32))
        return _strong(state)

    def reset(self, key, e_goal=None, plant=None) -> EnvState:
        """A fresh random initial state (docs/task.md, the MDP), of ``plant`` if given."""
        return self.reset_to(self.sample_ball(key, e_goal=e_goal), e_goal=e_goal, plant=plant)

    # ---- step --------------------------------------------------------------------------
    def _low_level(self, model, carry, _):
        data, geo_state, v_cmd = carry
        i = self.idx
        q = data.qpos[i.drone_qpos:i.drone_qpos + 7]
        qd = data.qvel[i.drone_dof:i.drone_dof + 6]
        rot = data.xmat[i.drone_body]
        thrusts, geo_state = geometric.control(
            self.geo, geo_state, q[:3], qd[:3], rot, qd[3:], self.tip_xy, v_cmd)
        data = data.replace(ctrl=thrusts)
        mj_step = physics_step(self.cfg.physics)

        def physics(d, _):
            return mj_step(model, d), None

        data, _ = jax.lax.scan(physics, data, None, length=self.n_sub,
                               unroll=unrolled(self.cfg.physics))
        return (data, geo_state, v_cmd), None

    def command(self, state: EnvState, a) -> jnp.ndarray:
        """v_rz,k from the increment (:func:`command_law`), the drone's measured vertical
        velocity read from the MJX state."""
        return command_law(self.cfg.task, state.v_cmd, state.data.qvel[self.idx.drone_dof + 2],
                           a, state.v_max)

    def step(self, state: EnvState, action, model=None) -> EnvState:
        """One 60 Hz step. ``model`` replaces the MJX model (robustness: perturbed masses
        and rope length as traced data, so one compile serves every variant)."""
        return self._step(state, action, self.model if model is None else model)

    def _step_with(self, state: EnvState, action, model) -> EnvState:
        task, rw = self.cfg.task, self.cfg.reward
        a = increment(task, action)
        v_cmd = self.command(state, a)
        (data, geo_state, _), _ = jax.lax.scan(
            functools.partial(self._low_level, model), (state.data, state.geo, v_cmd), None,
            length=self.n_low, unroll=unrolled(self.cfg.physics))

        i = self.idx
        p_b = data.qpos[i.ball_qpos]
        v_b = data.qvel[i.ball_dof]
        theta = data.qpos[i.beam_qpos]
        omega = data.qvel[i.beam_dof]
        e, full = observe(p_b, v_b, theta, omega, state.p_g, state.e1, state.e2, v_cmd, a)
        done = terminated(task, self.cfg.physics.beam_length, p_b, theta)
        r = reward_terms(rw, e, v_b, v_cmd, a, done, state.e_goal)
        reward = reward_sum(rw, r)
        return state.replace(
            data=data, geo=geo_state, v_cmd=v_cmd, a_prev=a, e1=e, e2=state.e1,
            obs=observation.actor_input(full, state.obs_mask, self.obs_idx), full_obs=full,
            reward=reward.astype(jnp.float32), done=done,
            t=state.t + 1, tension=rope_tension(data))

    def with_config(self, **sections) -> "BallBeamEnv":
        """A new env with some config sections replaced (e.g. task=...)."""
        return BallBeamEnv(dataclasses.replace(self.cfg, **sections))


# ---- the laws around the physics: one function each, called by env.step and by the C-engine
# rollout (experiments/sim2sim.py), so that changing one changes both ------------------------

def unrolled(physics) -> bool:
    """Whether the low-level periods and substeps run as straight-line code:
    ``physics.unroll_substeps``, or where it is None (the default) on an accelerator only.
    Unrolling saves a GPU one launch per loop iteration; on the CPU a loop costs nothing
    and the unrolled program only compiles longer. The arithmetic is the same either way."""
    if physics.unroll_substeps is not None:
        return bool(physics.unroll_substeps)
    return jax.default_backend() != "cpu"


def increment(task, action) -> jnp.ndarray:
    """The applied increment a_k: the controller's action clipped to +-a_max (float32 scalar)."""
    return jnp.clip(jnp.reshape(jnp.asarray(action, jnp.float32), ()), -task.a_max, task.a_max)


def command_law(task, v_cmd, v_meas, a, v_max) -> jnp.ndarray:
    """v_rz,k = clip(v_rz,k-1 + a_k, +-v_max); with ``velocity_mode="measured"`` the base is
    the drone's measured vertical velocity instead of the last command."""
    base = v_meas if task.velocity_mode == "measured" else v_cmd
    return jnp.clip(base + a, -v_max, v_max)


def observe(p_b, v_b, theta, omega, p_g, e1, e2, v_cmd, a):
    """(e, the observation vector): e = p_b - p_g and its backward differences from the last
    two errors, the measured ball and beam state, the command and the applied increment."""
    e = p_b - p_g
    return e, observation.vector(observation.Fields(
        e=e, de=e - e1, dde=e - 2.0 * e1 + e2, v_b=v_b, theta=theta, omega=omega, v_rz=v_cmd,
        a_prev=a))


def terminated(task, beam_length: float, p_b, theta) -> jnp.ndarray:
    """The beam past theta_max or the ball off either end of the beam."""
    return (jnp.abs(theta) > task.theta_max) | (p_b < 0.0) | (p_b > beam_length)


def reward_sum(rw: RewardConfig, r: dict):
    """The reward from its terms: the step cost (-(r_object + r_control)) capped at
    rw.cost_cap, plus r_failure and r_goal (why the cap: RewardConfig)."""
    return jnp.maximum(r["r_object"] + r["r_control"], -rw.cost_cap) + r["r_failure"] + r["r_goal"]


def check_failure_dominates(rw: RewardConfig, discounting: float) -> None:
    """ConfigError unless the failure penalty exceeds the discounted cost of every step to
    come (k5 >= cost_cap / (1 - gamma)), the condition under which ending early never pays."""
    bound = rw.cost_cap / (1.0 - discounting)
    if not rw.k5 >= bound * (1 - 1e-9):
        raise ConfigError(f"reward.k5 = {rw.k5:g} is below reward.cost_cap / (1 - gamma) = "
                          f"{bound:g}: dropping the ball would pay; raise k5 or lower cost_cap")


def reward_terms(rw: RewardConfig, e, v_b, v_cmd, a, done, e_goal) -> dict:
    """The four reward terms of docs/task.md (the MDP), apart, so trainers can log each one
    (the reward: :func:`reward_sum`, the step cost capped)."""
    ae = jnp.abs(e)
    return {
        "r_object": -rw.k1 * e**2 - rw.k2 * v_b**2,
        "r_control": -rw.k3 * v_cmd**2 - rw.k4 * a**2,
        "r_failure": jnp.where(done, -rw.k5, 0.0),
        "r_goal": jnp.where(
            ae < e_goal,
            (rw.c - (rw.c - rw.c_min) / e_goal * ae) * jnp.exp(-rw.k6 * jnp.abs(v_b)),
            0.0),
    }


def rope_tension(data: mjx.Data) -> jnp.ndarray:
    """Rope tension in N: the only constraint row is the rope's length limit."""
    return jnp.sum(data._impl.efc_force)


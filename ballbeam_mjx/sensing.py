"""What a controller sees: the true full observation through sensors (docs/beyond.md).

One pure function, :func:`observe`, turns the simulator's true full observation
o = [e, e', e'', v_b, theta, omega, v_rz, a_prev] into the controller's input, in four
composable stages:

1. Gaussian noise on the measured signals e, v_b, theta, omega (std ``NOISE_STD`` times a
   scale, the single definition of the noise model for evaluation and training);
2. e' and e'' differenced from the NOISY e, as a real differentiator sees them (v_rz and
   a_prev are the drone's own command and increment: exact);
3. an optional one-step delay (the controller sees the previous step's measurement);
4. an optional filter (:func:`filtered_obs`): e, e' and e'' from a first-order low-pass on
   e and one on its derivative, the ONE filter of every controller on PID's information
   under noise (the filtered PID's law in control/pid.py, the noise-trained RL actors);
5. an optional history of the last K seen observations, frames NEWEST FIRST
   (frame 0 is the current one), filled with the initial observation at episode start.

A small state pytree (:class:`SensorState`) carries the previous noisy e's, the delayed
observation, the history and the PRNG key, so the pipeline jits and vmaps (one state per
episode) and serves evaluate.rollout and training alike. Noise scale and delay are traced
arguments, so one compiled program serves every noise level.

With scale 0 the measurement is the true observation bit for bit (e' and e'' the
environment's own), so a noiseless disturbed rollout equals the nominal one.
"""

from __future__ import annotations

import flax.struct
import jax
import jax.numpy as jnp

from . import observation
from .observation import IDX

# Observation noise at scale 1: e (m), v_b (m/s), theta (rad), omega (rad/s): about a 1 mm
# position sensor, an encoder on the hinge and their differentiated rates.
NOISE_STD = (1e-3, 0.01, 0.005, 0.05)
NOISY = observation.index("e", "v_b", "theta", "omega")  # the fields NOISE_STD applies to
# (Tf, Te) in s of the filter the noise-trained RL actors read e, e', e'' through: about
# what the filtered PID's search picks at noise x1 (its own (Tf, Te) are searched gains).
FILTER = (0.05, 0.05)


@flax.struct.dataclass
class FilterState:
    ef: jnp.ndarray  # filtered e at k-1
    d: jnp.ndarray  # filtered derivative D_{k-1} (m/s)


def filter_init(e0) -> FilterState:
    """At rest on e_0: filtered e = e_0, derivative 0 (as the env's e' and e'' start)."""
    e0 = jnp.asarray(e0, jnp.float32)
    return FilterState(ef=e0, d=jnp.zeros_like(e0))


def filter_update(st: FilterState, e, tf, te, dt: float) -> FilterState:
    """One step of the filter, by backward Euler: Te de_f/dt + e_f = e on e, and
    Tf dD/dt + D = de_f/dt on its derivative:

        e_f,k = e_k + Te / (Te + dt) (e_f,k-1 - e_k)
        D_k   = (Tf D_k-1 + (e_f,k - e_f,k-1)) / (Tf + dt)

    At Tf = Te = 0 it passes e through and D_k = e'_k / dt; the forms keep tiny constants
    within rounding of that (the PID's Kp Td / dt amplifies an ulp of e hundreds of times)."""
    ef = e + te / (te + dt) * (st.ef - e)
    return FilterState(ef=ef, d=(tf * st.d + (ef - st.ef)) / (tf + dt))


def filtered_obs(st: FilterState, obs, tf, te, dt: float):
    """The observation with e, e', e'' replaced by the filter's: e_f, e_f - e_f,k-1 and
    (D_k - D_k-1) dt (per-step differences, as the env's e' and e''). Returns (obs, state)."""
    new = filter_update(st, obs[IDX.e], tf, te, dt)
    f = observation.fields(obs)._replace(e=new.ef, de=new.ef - st.ef, dde=(new.d - st.d) * dt)
    return observation.vector(f), new


@flax.struct.dataclass
class SensorState:
    prev_e: jnp.ndarray  # (2,) the last two measured e's: e_{k-1}, e_{k-2}
    prev_seen: jnp.ndarray  # [SIZE] the last step's measurement (what a delayed sensor shows)
    frames: jnp.ndarray  # [K, SIZE] the last K observations the controller saw, newest first
    key: jnp.ndarray  # PRNG key of the noise
    filt: FilterState  # the filter's state (used when observe is given one)


def initial_frames(full_obs0, history: int) -> jnp.ndarray:
    """The history at episode start: the initial observation in every frame."""
    return jnp.broadcast_to(jnp.asarray(full_obs0, jnp.float32), (history, observation.SIZE))


def push(frames, obs) -> jnp.ndarray:
    """The history after seeing ``obs``: it becomes frame 0, the oldest frame drops out."""
    return jnp.concatenate([obs[None], frames[:-1]])[:frames.shape[0]]


def init(full_obs0, key, history: int = 0) -> SensorState:
    """The state at episode start: an error history at rest on e_0, the initial observation
    as the delayed measurement and in every history frame."""
    full_obs0 = jnp.asarray(full_obs0, jnp.float32)
    e0 = full_obs0[IDX.e]
    return SensorState(prev_e=jnp.stack([e0, e0]), prev_seen=full_obs0,
                       frames=initial_frames(full_obs0, history), key=key, filt=filter_init(e0))


def restart(state: SensorState, full_obs0, done=True) -> SensorState:
    """A new episode where ``done`` (the key chain continues): for auto-resetting training
    envs, ``restart(s, reset_state.full_obs, done)`` under vmap."""
    fresh = init(full_obs0, state.key, state.frames.shape[0])
    return jax.tree_util.tree_map(lambda f, s: jnp.where(done, f, s), fresh, state)


def measure(full_obs, prev_e, key, scale):
    """The full observation through noisy sensors: noise on e, v_b, theta, omega; e' and
    e'' from the noisy e and the previous noisy e's; v_rz, a_prev exact."""
    z = jax.random.normal(key, (len(NOISY),)) * jnp.asarray(NOISE_STD, jnp.float32) * scale
    f = observation.fields(full_obs)
    e = f.e + z[0]
    de, dde = e - prev_e[0], e - 2.0 * prev_e[0] + prev_e[1]
    noisy = f._replace(e=e, de=de, dde=dde, v_b=f.v_b + z[1], theta=f.theta + z[2],
                       omega=f.omega + z[3])
    return jnp.where(scale > 0, observation.vector(noisy), full_obs)


def observe(state: SensorState, full_obs, scale, delay=0, filt=None):
    """One step of the pipeline: (what the controller sees, new state).

    ``scale`` multiplies NOISE_STD (0: exact); ``delay`` > 0 shows the previous step's
    measurement; ``filt`` = (Tf, Te, dt) passes it through :func:`filtered_obs`. The
    result is the [SIZE] observation, or with K history frames the [K, SIZE] stack of the last
    K, newest first."""
    key, k_noise = jax.random.split(state.key)
    seen = measure(full_obs, state.prev_e, k_noise, scale)
    obs = jnp.where(jnp.asarray(delay) > 0, state.prev_seen, seen)
    filt_state = state.filt
    if filt is not None:
        obs, filt_state = filtered_obs(state.filt, obs, *filt)
    frames = push(state.frames, obs)
    new = SensorState(prev_e=jnp.stack([seen[IDX.e], state.prev_e[0]]), prev_seen=seen,
                      frames=frames, key=key, filt=filt_state)
    return (frames if frames.shape[0] else obs), new


def shift_goal(state: SensorState, shift) -> SensorState:
    """A goal change moves every stored e by ``shift`` (old goal - new goal), as if the new
    goal had always held: e' and e'' keep measuring the ball's motion (a bumpless switch)."""
    return state.replace(prev_e=state.prev_e + shift,
                         prev_seen=state.prev_seen.at[IDX.e].add(shift),
                         frames=state.frames.at[:, IDX.e].add(shift),
                         filt=state.filt.replace(ef=state.filt.ef + shift))


def noise_keys(seed: int, episodes: int) -> jnp.ndarray:
    """The per-episode noise keys of an evaluation set drawn from ``seed``: the same draws
    for every controller (and disjoint from the initial states' own key)."""
    return jax.random.split(jax.random.PRNGKey(seed + 1), episodes)

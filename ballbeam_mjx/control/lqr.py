"""A full-observation linear controller: discrete LQR on a model identified from rollouts.

The question it answers (issue 5): with the full 8 signals but a LINEAR law, how close does
a controller get to the RL policy? If it matches, RL's edge is the information, not the
nonlinearity.

Why identified rather than differentiated: the observation o = [e, e', e'', v_b, theta,
omega, v_rz, a_prev] is not the simulator's state (MJX positions and velocities, rotor
speeds, the SE(3) integrators: ~40 numbers), so an autodiff Jacobian of ``env.step`` is a
model in a state the controller cannot read. Least squares on closed-loop rollouts around
the balanced equilibrium (the whole hierarchy: MJX physics + SE(3) controller at 60/180 Hz,
a stabilising PID with a random dither for excitation) gives the best linear predictor
o_{k+1} = A o_k + B a_{k+1} in the observed signals, with the exact rows for the signals
that are bookkeeping (e', e'', v_rz, a_prev). The gain is then a_k = -K o_k, clipped to
+-a_max and integrated under the cap v_max by the environment, like PID and RL.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import scipy.linalg

from ..config import RewardConfig
from .base import Controller

DYNAMIC_ROWS = (0, 3, 4, 5)  # e, v_b, theta, omega: fitted; the rest follow exactly


class LinearModel(NamedTuple):
    A: np.ndarray  # (8, 8)
    B: np.ndarray  # (8,)
    residual_std: np.ndarray  # (4,) one-step prediction error of the fitted rows
    samples: int


def observations_from_traces(tr: dict) -> tuple[np.ndarray, np.ndarray]:
    """Rebuild the full observations o_k and applied increments a_k from rollout traces
    (arrays [episodes, T+1]); returns (o [episodes, T+1, 8], a [episodes, T+1])."""
    e = np.asarray(tr["e"], np.float64)
    e1 = np.concatenate([e[:, :1], e[:, :-1]], axis=1)
    e2 = np.concatenate([e1[:, :1], e1[:, :-1]], axis=1)
    a = np.asarray(tr["a"], np.float64)
    o = np.stack([e, e - e1, e - 2 * e1 + e2, tr["v_b"], tr["theta"], tr["omega"], tr["v_rz"], a],
                 axis=-1)
    return o, a


def fit(o: np.ndarray, a: np.ndarray, valid: np.ndarray, ridge: float = 1e-8) -> LinearModel:
    """Least squares o_{k+1}[dyn] = [o_k, a_{k+1}] theta over the samples where ``valid``
    ([episodes, T+1], True at k+1 when step k -> k+1 is usable; k >= 2 so the differences
    are real), then the exact bookkeeping rows."""
    use = np.asarray(valid)[:, 3:]
    X = np.concatenate([o[:, 2:-1], a[:, 3:, None]], axis=-1)[use]
    Y = o[:, 3:][use][:, list(DYNAMIC_ROWS)]
    scale = np.maximum(X.std(0), 1e-12)
    Xs = X / scale
    theta = np.linalg.solve(Xs.T @ Xs + ridge * len(Xs) * np.eye(9), Xs.T @ Y) / scale[:, None]
    res = Y - X @ theta
    A, B = np.zeros((8, 8)), np.zeros(8)
    for r, i in enumerate(DYNAMIC_ROWS):
        A[i], B[i] = theta[:8, r], theta[8, r]
    A[1] = A[0] - np.eye(8)[0]  # e'_{k+1} = e_{k+1} - e_k
    B[1] = B[0]
    A[2] = A[0] - np.eye(8)[0] - np.eye(8)[1]  # e''_{k+1} = e_{k+1} - e_k - e'_k
    B[2] = B[0]
    A[6, 6], B[6] = 1.0, 1.0  # v_rz,k+1 = v_rz,k + a (inside the cap)
    B[7] = 1.0  # a_prev,k+1 = a
    return LinearModel(A=A, B=B, residual_std=res.std(0), samples=len(X))


def weights(q_e_scale: float = 1.0, rw: RewardConfig = RewardConfig()):
    """Q and R from the reward's quadratic terms (k1 e^2, k2 v_b^2, k3 v_rz^2, k4 a^2), the
    error weight scaled by ``q_e_scale`` (the one knob the design searches)."""
    q = np.full(8, 1e-6)
    q[0] += rw.k1 * q_e_scale
    q[3] += rw.k2
    q[6] += rw.k3
    return np.diag(q), np.array([[rw.k4]])


def dlqr(model: LinearModel, Q: np.ndarray, R: np.ndarray) -> np.ndarray:
    """The discrete LQR gain K (8,) for a = -K o."""
    A, B = model.A, model.B[:, None]
    P = scipy.linalg.solve_discrete_are(A, B, Q, R)
    K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    return K[0]


def closed_loop_radius(model: LinearModel, K: np.ndarray) -> float:
    """Spectral radius of A - B K (< 1: the identified loop is stable)."""
    return float(np.max(np.abs(np.linalg.eigvals(model.A - np.outer(model.B, K)))))


def make_controller() -> Controller:
    """LQR as a Controller: params are K (8,); reads the full observation; stateless."""

    def init(params, full_obs):
        return jnp.zeros((), jnp.float32)

    def act(params, cstate, full_obs):
        return -jnp.dot(params, full_obs), cstate

    return Controller(name="lqr", init=init, act=act)


def dithered(base: Controller, amplitude: float) -> Controller:
    """``base`` plus uniform noise in +-amplitude on every action: excitation for the
    identification rollouts (the key comes from the episode's initial error)."""

    def init(params, full_obs):
        seed = jax.lax.bitcast_convert_type(full_obs[0], jnp.int32)
        return base.init(params, full_obs), jax.random.PRNGKey(seed)

    def act(params, cstate, full_obs):
        inner, key = cstate
        key, k = jax.random.split(key)
        a, inner = base.act(params, inner, full_obs)
        return a + amplitude * jax.random.uniform(k, (), minval=-1.0, maxval=1.0), (inner, key)

    return Controller(name=f"{base.name}+dither", init=init, act=act)

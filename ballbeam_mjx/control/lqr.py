"""A full-observation linear controller: discrete LQR on a model identified from rollouts.

The question it answers (docs/beyond.md): with every observed signal but a LINEAR law, how close does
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

LQG (Table V, sensor noise) is the same gain on a steady-state Kalman estimate of the observation
vector, on the same identified model, with the sensors' noise model as measurement noise
and the identification's one-step residuals as process noise.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import flax.struct
import jax
import jax.numpy as jnp
import numpy as np
import scipy.linalg

from .. import observation
from ..config import ConfigError, RewardConfig
from ..observation import IDX, SIZE
from ..sensing import NOISE_STD
from .base import Controller

# e, v_b, theta, omega: fitted; the rest follow exactly
DYNAMIC_ROWS = observation.index("e", "v_b", "theta", "omega")


class LinearModel(NamedTuple):
    A: np.ndarray  # [SIZE, SIZE]
    B: np.ndarray  # [SIZE]
    residual_std: np.ndarray  # (4,) one-step prediction error of the fitted rows
    samples: int


def observations_from_traces(tr: dict) -> tuple[np.ndarray, np.ndarray]:
    """Rebuild the full observations o_k and applied increments a_k from rollout traces
    (arrays [episodes, T+1]); returns (o [episodes, T+1, SIZE], a [episodes, T+1])."""
    e = np.asarray(tr["e"], np.float64)
    e1 = np.concatenate([e[:, :1], e[:, :-1]], axis=1)
    e2 = np.concatenate([e1[:, :1], e1[:, :-1]], axis=1)
    a = np.asarray(tr["a"], np.float64)
    o = np.stack(observation.Fields(e=e, de=e - e1, dde=e - 2 * e1 + e2, v_b=tr["v_b"],
                                    theta=tr["theta"], omega=tr["omega"], v_rz=tr["v_rz"],
                                    a_prev=a), axis=-1)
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
    theta = np.linalg.solve(Xs.T @ Xs + ridge * len(Xs) * np.eye(SIZE + 1), Xs.T @ Y) / scale[:, None]
    res = Y - X @ theta
    A, B, eye = np.zeros((SIZE, SIZE)), np.zeros(SIZE), np.eye(SIZE)
    for r, i in enumerate(DYNAMIC_ROWS):
        A[i], B[i] = theta[:SIZE, r], theta[SIZE, r]
    A[IDX.de] = A[IDX.e] - eye[IDX.e]  # e'_{k+1} = e_{k+1} - e_k
    B[IDX.de] = B[IDX.e]
    A[IDX.dde] = A[IDX.e] - eye[IDX.e] - eye[IDX.de]  # e''_{k+1} = e_{k+1} - e_k - e'_k
    B[IDX.dde] = B[IDX.e]
    A[IDX.v_rz, IDX.v_rz], B[IDX.v_rz] = 1.0, 1.0  # v_rz,k+1 = v_rz,k + a (inside the cap)
    B[IDX.a_prev] = 1.0  # a_prev,k+1 = a
    return LinearModel(A=A, B=B, residual_std=res.std(0), samples=len(X))


def weights(q_e_scale: float = 1.0, rw: RewardConfig = RewardConfig()):
    """Q and R from the reward's quadratic terms (k1 e^2, k2 v_b^2, k3 v_rz^2, k4 a^2), the
    error weight scaled by ``q_e_scale`` (the one knob the design searches)."""
    q = np.full(SIZE, 1e-6)
    q[IDX.e] += rw.k1 * q_e_scale
    q[IDX.v_b] += rw.k2
    q[IDX.v_rz] += rw.k3
    return np.diag(q), np.array([[rw.k4]])


def dlqr(model: LinearModel, Q: np.ndarray, R: np.ndarray) -> np.ndarray:
    """The discrete LQR gain K [SIZE] for a = -K o."""
    A, B = model.A, model.B[:, None]
    P = scipy.linalg.solve_discrete_are(A, B, Q, R)
    K = np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)
    return K[0]


def closed_loop_radius(model: LinearModel, K: np.ndarray) -> float:
    """Spectral radius of A - B K (< 1: the identified loop is stable)."""
    return float(np.max(np.abs(np.linalg.eigvals(model.A - np.outer(model.B, K)))))


# Full float32 in the controllers' products: on a GPU, XLA's default precision rounds
# float32 matmul operands to TF32 (10 mantissa bits), and the filter's one-step increments
# (1e-5 m on e') drown in that rounding of x ~ 0.1 m: LQG emulated with TF32-rounded
# operands on the CPU falls from SR 100% to 0% at noise x0.
HIGHEST = jax.lax.Precision.HIGHEST


def make_controller() -> Controller:
    """LQR as a Controller: params are K [SIZE]; reads the whole observation; stateless."""

    def init(params, full_obs):
        return jnp.zeros((), jnp.float32)

    def act(params, cstate, full_obs):
        return -jnp.dot(params, full_obs, precision=HIGHEST), cstate

    return Controller(name="lqr", init=init, act=act)


# ---- LQG: the LQR gain on a steady-state Kalman estimate (Table V) ---------------------------
# e, v_b, theta, omega (noisy sensors, in NOISE_STD's order); v_rz, a_prev (exact)
MEASURED = observation.index("e", "v_b", "theta", "omega", "v_rz", "a_prev")
# v_rz and a_prev are known exactly, but the model's rows for them are wrong whenever the
# cap or the clip acts: a process noise of about one increment and a measurement noise
# 1e4 times smaller make the filter take them as measured (gain 1 - 1e-8).
EXACT_STD = 1e-6
BOOKKEEPING_STD = 1e-2
COV_FLOOR = 1e-20  # on the process covariance's diagonal: keeps the Riccati equation regular


@flax.struct.dataclass
class LQGParams:
    K: jnp.ndarray  # [SIZE] the LQR gain, a = -K x_hat
    A: jnp.ndarray  # [SIZE, SIZE] the identified model the filter predicts with
    B: jnp.ndarray  # [SIZE]
    L: jnp.ndarray  # [SIZE, len(MEASURED)] steady-state Kalman gain on the MEASURED channels


def kalman_gain(A: np.ndarray, C: np.ndarray, Qw: np.ndarray, Rv: np.ndarray):
    """Steady-state Kalman filter of x_k+1 = A x_k + B u_k + w, y_k = C x_k + v (w ~ Qw,
    v ~ Rv), in predict-then-correct form: (L, P) with P the prior covariance from the
    filter's Riccati equation and x_hat = x_pred + L (y - C x_pred)."""
    P = scipy.linalg.solve_discrete_are(A.T, C.T, Qw, Rv)
    L = P @ C.T @ np.linalg.inv(C @ P @ C.T + Rv)
    return L, P


def kalman_update(A, B, L, C, x_prev, u_prev, y):
    """One filter step: predict from the last estimate and the applied input, correct with
    the measurement (numpy or jax arrays; jax at full float32 precision, see HIGHEST)."""
    mm = np.matmul if isinstance(x_prev, np.ndarray) else functools.partial(
        jnp.matmul, precision=HIGHEST)
    x_pred = mm(A, x_prev) + B * u_prev
    return x_pred + mm(L, y - mm(C, x_pred))


def noise_covariances(model: LinearModel, noise_scale: float = 1.0):
    """(Qw, Rv) of the identified model in the full observation: process noise from the
    identification's one-step residuals (the e residual enters e, e' and e'' alike, as
    they are differences of e), measurement noise from the sensors' noise model."""
    if not noise_scale > 0:
        raise ConfigError(f"LQG: the design noise scale must be positive (zero noise is LQR), "
                          f"got {noise_scale}")
    G = np.zeros((SIZE, len(DYNAMIC_ROWS)))  # residual (a fitted row) -> the fields it enters
    G[list(observation.index("e", "de", "dde")), 0] = 1.0
    for col, i in enumerate(DYNAMIC_ROWS[1:], 1):
        G[i, col] = 1.0
    Qw = G @ np.diag(np.asarray(model.residual_std, np.float64) ** 2) @ G.T
    Qw[IDX.v_rz, IDX.v_rz] = Qw[IDX.a_prev, IDX.a_prev] = BOOKKEEPING_STD**2
    Qw += COV_FLOOR * np.eye(SIZE)
    std = np.r_[noise_scale * np.asarray(NOISE_STD, np.float64), EXACT_STD, EXACT_STD]
    return Qw, np.diag(std**2)


def measurement_matrix() -> np.ndarray:
    return np.eye(SIZE)[list(MEASURED)]


def lqg_params(model: LinearModel, K: np.ndarray, noise_scale: float = 1.0) -> LQGParams:
    """The LQG of gain K designed for the sensors at ``noise_scale`` x NOISE_STD."""
    L, _ = kalman_gain(model.A, measurement_matrix(), *noise_covariances(model, noise_scale))
    f = lambda x: jnp.asarray(x, jnp.float32)
    return LQGParams(K=f(K), A=f(model.A), B=f(model.B), L=f(L))


def make_lqg_controller() -> Controller:
    """LQG as a Controller: params LQGParams, state the estimate x_hat [SIZE]. The filter
    predicts with the increment the drone reports as applied (a_prev, after the clip),
    and starts on the initial observation (the system at rest there)."""
    C = jnp.asarray(measurement_matrix(), jnp.float32)

    def init(params, full_obs):
        return jnp.asarray(full_obs, jnp.float32)

    def act(params, x_prev, full_obs):
        y = jnp.matmul(C, full_obs, precision=HIGHEST)
        x = kalman_update(params.A, params.B, params.L, C, x_prev, full_obs[IDX.a_prev], y)
        return -jnp.dot(params.K, x, precision=HIGHEST), x

    def retarget(params, x, shift):
        return x.at[IDX.e].add(shift)

    return Controller(name="lqg", init=init, act=act, retarget=retarget)


def dithered(base: Controller, amplitude: float) -> Controller:
    """``base`` plus uniform noise in +-amplitude on every action: excitation for the
    identification rollouts (the key comes from the episode's initial error)."""

    def init(params, full_obs):
        seed = jax.lax.bitcast_convert_type(full_obs[IDX.e], jnp.int32)
        return base.init(params, full_obs), jax.random.PRNGKey(seed)

    def act(params, cstate, full_obs):
        inner, key = cstate
        key, k = jax.random.split(key)
        a, inner = base.act(params, inner, full_obs)
        return a + amplitude * jax.random.uniform(k, (), minval=-1.0, maxval=1.0), (inner, key)

    def retarget(params, cstate, shift):
        return base.retarget(params, cstate[0], shift), cstate[1]

    return Controller(name=f"{base.name}+dither", init=init, act=act, retarget=retarget)

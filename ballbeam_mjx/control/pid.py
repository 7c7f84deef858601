"""Incremental (velocity-form) PID, the paper's high-level baseline (SPEC section 4).

    a_k = Kp e'_k + (Kp dt / Ti) e_k + (Kp Td / dt) e''_k

Summed over steps this is a positional PID on the velocity command, which is why the
environment integrates increments into v_rz. The controller keeps its own error history
(e_{k-1}, e_{k-2}), initialised to e_0, so a ball at rest is first moved by the Ti term.
"""

from __future__ import annotations

import flax.struct
import jax.numpy as jnp

from .base import Controller


@flax.struct.dataclass
class PIDGains:
    kp: jnp.ndarray
    ti: jnp.ndarray  # s
    td: jnp.ndarray  # s

    @classmethod
    def make(cls, kp, ti, td) -> "PIDGains":
        f = lambda x: jnp.asarray(x, jnp.float32)
        return cls(kp=f(kp), ti=f(ti), td=f(td))


@flax.struct.dataclass
class PIDHistory:
    e1: jnp.ndarray  # e_{k-1}
    e2: jnp.ndarray  # e_{k-2}


def increment(gains: PIDGains, e, hist: PIDHistory, dt: float):
    """One incremental-PID step: returns (a_k, new history)."""
    de = e - hist.e1
    dde = e - 2.0 * hist.e1 + hist.e2
    a = gains.kp * de + gains.kp * dt / gains.ti * e + gains.kp * gains.td / dt * dde
    return a, PIDHistory(e1=e, e2=hist.e1)


def positional(gains: PIDGains, errors, dt: float):
    """Positional PID u_k = Kp (e_k + dt/Ti sum_{j<=k} e_j + Td/dt (e_k - e_{k-1})), e_{-1} = e_0.

    Its first difference is the incremental law; kept for the equivalence test.
    """
    errors = jnp.asarray(errors, jnp.float32)
    prev = jnp.concatenate([errors[:1], errors[:-1]])
    return gains.kp * (errors + dt / gains.ti * jnp.cumsum(errors) + gains.td / dt * (errors - prev))


def make_controller(dt: float) -> Controller:
    """PID as a Controller: params are PIDGains, the state its error history; reads e only."""

    def init(params, full_obs):
        e0 = full_obs[0]
        return PIDHistory(e1=e0, e2=e0)

    def act(params, hist, full_obs):
        return increment(params, full_obs[0], hist, dt)

    return Controller(name="pid", init=init, act=act)
